"""A component's learning at the start of a run: its dataset, servoing state, model and trainer."""

from __future__ import annotations

import logging

import numpy as np

from behaviors.context import ServoContext
from cell.running.training import TrainingSupervisor
from core.cell_config import TrainingExecution
from core.crop_log import CropLog
from core.crops import ServoViews
from core.dataset import Dataset, DatasetError
from core.errors import CellError, ModelError
from core.recipe import Recipe
from core.servo_state import ServoState
from core.tracking import Tracker
from core.workspace import DATASET_DIR, EventLog, Workspace
from models.loading import load_for_recipe

logger = logging.getLogger(__name__)


def open_servo_context(
    recipe: Recipe, views: ServoViews, workspace: Workspace, events: EventLog, sample_rng: np.random.Generator,
    crop_log: CropLog | None = None, execution: TrainingExecution | None = None, tracker: Tracker | None = None,
) -> ServoContext:
    """The component's ServoContext: a dataset that does not fit the recipe turns collection off, a
    model in use that cannot be loaded turns servoing off; both say why in the run's notes."""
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
    return context
