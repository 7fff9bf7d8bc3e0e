"""A component's learning at the start of a run: its dataset, servoing state, model and trainer."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from behaviors.context import ServoContext
from cell.running.training import TrainingSupervisor
from core.cell_config import TrainingExecution
from core.crop_log import CropLog
from core.crops import ServoViews
from core.dataset import Dataset, DatasetError
from core.errors import CellError, ModelError
from core.prior import as_state, prior_checkpoint, prior_for
from core.recipe import Recipe
from core.servo_state import PROVISIONAL, ServoState, provisional_limit_mm
from core.tracking import Tracker
from core.workspace import CHECKPOINT_FILE, DATASET_DIR, MODELS_DIR, EventLog, Workspace
from models.loading import load_for_recipe

logger = logging.getLogger(__name__)


def open_servo_context(
    recipe: Recipe, views: ServoViews, workspace: Workspace, events: EventLog, sample_rng: np.random.Generator,
    crop_log: CropLog | None = None, execution: TrainingExecution | None = None, tracker: Tracker | None = None,
    use_prior: bool = True,
) -> ServoContext:
    """The component's ServoContext: a dataset that does not fit the recipe turns collection off, a
    model in use that cannot be loaded turns servoing off; both say why in the run's notes. A
    component with no model of its own servoes with the workspace's prior where it may (`attach_prior`)."""
    component_dir = workspace.component_dir(recipe.name)
    try:
        state = ServoState.load(component_dir, recipe.collection.insertions)
    except ValueError as exc:
        raise CellError(str(exc)) from None
    context = ServoContext(
        recipe=recipe, cameras=views.cameras, crops=views.crops, windows=views.windows, component_dir=component_dir,
        dataset=Dataset(component_dir / DATASET_DIR).open(), state=state, trainer=TrainingSupervisor(component_dir, execution),
        load_model=load_for_recipe, sample_rng=sample_rng, events=events, crop_log=crop_log, tracker=tracker,
    )
    if crop_log is not None:
        crop_log.describe(recipe.name, views)
    try:
        context.dataset.samples(context.crop_parameters)
    except DatasetError as exc:
        logger.error("%s: %s; collection and training are off, the cell keeps inserting with spiral search", recipe.name, exc)
        context.collection_enabled = False
        context.notes.append(str(exc))
    if state.enabled and state.model is not None:
        try:
            context.predictor = load_for_recipe(component_dir / state.model, recipe)
            events.write("model_loaded", model=state.model, val_rmse_mm=state.val_rmse_mm)
        except ModelError as exc:
            logger.error("%s: %s; servoing stays off until a new model passes the gate", recipe.name, exc)
            context.notes.append(str(exc))
            state.enabled = False
            state.trained_on_insertions = 0
    elif state.enabled:
        state.enabled = False
    context.use_prior = use_prior
    if wants_prior(context):
        attach_prior(context, workspace.root)
    return context


def wants_prior(context: ServoContext) -> bool:
    """A component with no model of its own (never trained, not relearning) and no prior yet, that may use one."""
    state = context.state
    return (context.use_prior and context.collection_enabled and not state.enabled and state.model is None
            and state.prior is None and state.trained_on_insertions == 0 and state.validation_from is None)


def attach_prior(context: ServoContext, workspace_root: Path) -> bool:
    """The workspace's prior for a component with no model (`core.prior.prior_for`): its checkpoint is
    copied into the component's models (the state names a model of its own directory, and a later prior
    version does not change it), its own models start from it, and where its estimate allows, the
    component servoes provisionally with it. True when servoing."""
    recipe, state, component_dir = context.recipe, context.state, context.component_dir
    limit = provisional_limit_mm(recipe)
    version, servoes, why = prior_for(workspace_root, recipe, limit)
    if version is None:
        logger.info("%s: no prior: %s", recipe.name, why)
        return False
    estimate = version.estimate_mm(recipe)
    target = component_dir / MODELS_DIR / f"prior-v{version.version}" / CHECKPOINT_FILE
    source = prior_checkpoint(workspace_root, version)
    try:
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            for companion in source.parent.iterdir():
                if companion.is_file():
                    shutil.copy2(companion, target.parent / companion.name)
        predictor = load_for_recipe(target, recipe) if servoes else None
    except (OSError, ModelError) as exc:
        logger.error("%s: the prior v%d could not be used (%s); starting without it", recipe.name, version.version, exc)
        context.notes.append(f"prior v{version.version} not used: {exc}")
        return False
    model = str(target.relative_to(component_dir))
    state.prior = as_state(version, model, estimate, servoes)
    figures = {"estimate_mm": None if estimate is None else round(estimate, 5), "prior_version": version.version,
               "components": version.components, "provisional_limit_mm": limit}
    if not servoes:
        state.history.append({"event": "prior_to_start_from", "model": model, **figures, "why": f"{why}: its own models start from it"})
        state.save(component_dir)
        context.event("prior_to_start_from", model=model, why=why, **figures)
        logger.info("%s: not servoing with the prior (%s); its own models start from it", recipe.name, why)
        return False
    assert estimate is not None
    context.predictor = predictor
    state.enabled, state.stage, state.model = True, PROVISIONAL, model
    state.val_rmse_mm, state.model_insertions, state.model_networks = estimate, 0, 1
    state.servoed, state.monitor, state.monitor_verdict = {}, [], None
    state.history.append({"event": "servo_prior", "model": model, **figures, "why": why})
    state.save(component_dir)
    context.event("servo_prior", model=model, **figures)
    if context.tracker is not None:
        context.tracker.switched_on(recipe.name, target.parent, PROVISIONAL, f"servoing with {why}", figures)
    logger.info("%s: servoing provisionally with %s", recipe.name, why)
    return True
