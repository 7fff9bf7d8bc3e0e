"""The cell's prior: one network trained on every component the workspace has data for, which a
component with no model of its own servoes with from its first cycle (no torch here).

The network predicts the same quantity for every part: how far the pins sit from their holes along
a camera's error direction, as a fraction of the crop's span. A crop cut for any recipe at the
same size in pixels is therefore an input it knows, whatever the recipe's span in millimetres.

How well it serves a component it has never seen is estimated leave one component out: for each
component it trained on, a network trained on the others is judged on all of that component's
insertions. The prior's estimate for a new component is the worst of those errors, as a fraction of
the crop, times the new component's span (`PriorRecord.estimate_mm`). The estimate rests on a few
components, not on a confidence bound: the drift monitor's evidence of the servoed cycles (which
withdraws a provisional model that does not pay) is what guards the new component."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from core.dataset import DatasetError
from core.recipe import Recipe
from core.workspace import DATASET_DIR, PRIOR_DIR, PRIOR_FILE, write_json_atomic

MIN_SOURCE_INSERTIONS = 3  # a component with fewer committed insertions teaches the prior little and is left out


class PriorSource(BaseModel):
    """One component the prior trained on, as its dataset stood."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    component: str
    insertions: int
    crop_span_mm: float
    recipe_hash: str | None = None
    loco_rmse_y: float | None = None  # a network trained on the other sources, on all of this one's insertions
    loco_rmse_mm: float | None = None  # ... in this component's millimetres


class PriorVersion(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    version: int
    model: str  # relative to the prior's directory
    architecture: str
    input_px: int | None
    crop_size_px: int
    samples_per_insertion: int
    sources: list[PriorSource]
    trained_at: str
    train_s: float
    val_rmse_y: float  # on held-out insertions of the sources themselves (not an estimate for a new component)

    @property
    def components(self) -> list[str]:
        return [source.component for source in self.sources]

    @property
    def loco_rmse_y(self) -> float | None:
        """The worst leave-one-component-out error, as a fraction of the crop (None: fewer than two sources)."""
        values = [source.loco_rmse_y for source in self.sources if source.loco_rmse_y is not None]
        return max(values) if len(values) >= 2 else None

    def estimate_mm(self, recipe: Recipe) -> float | None:
        """What the prior is expected to err by on `recipe`, a component it never saw."""
        loco = self.loco_rmse_y
        return None if loco is None else loco * recipe.servo.crop_span_mm


class PriorRecord(BaseModel):
    """`_prior/prior.json`: every prior version trained in the workspace; the newest is in use."""

    model_config = ConfigDict(extra="forbid")

    versions: list[PriorVersion] = Field(default_factory=list)

    @property
    def current(self) -> PriorVersion | None:
        return self.versions[-1] if self.versions else None


def prior_dir(workspace_root: Path) -> Path:
    return workspace_root / PRIOR_DIR


def load_prior(workspace_root: Path) -> PriorRecord:
    path = prior_dir(workspace_root) / PRIOR_FILE
    if not path.is_file():
        return PriorRecord()
    try:
        return PriorRecord.model_validate(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, json.JSONDecodeError, ValidationError) as exc:
        raise DatasetError(f"{path}: unreadable prior record ({str(exc).splitlines()[0]}); move it aside and train the prior "
                           "again with `cell prior`") from None


def save_prior(workspace_root: Path, record: PriorRecord) -> None:
    write_json_atomic(prior_dir(workspace_root) / PRIOR_FILE, record.model_dump())


def source_datasets(workspace_root: Path, crop_size_px: int, exclude: frozenset[str] = frozenset()) -> dict[str, Path]:
    """The components whose datasets can teach a prior at this crop size: at least
    MIN_SOURCE_INSERTIONS committed insertions, all cut at `crop_size_px`, by name."""
    found: dict[str, Path] = {}
    if not workspace_root.is_dir():
        return found
    for component_dir in sorted(path for path in workspace_root.iterdir() if path.is_dir() and path.name[:1].isalnum()):
        if component_dir.name in exclude:
            continue
        insertions = component_dir / DATASET_DIR / "insertions"
        labelled = sorted(insertions.glob("[0-9]*/labels.json")) if insertions.is_dir() else []
        if len(labelled) < MIN_SOURCE_INSERTIONS:
            continue
        sizes = {json.loads(path.read_text(encoding="utf-8")).get("crop", {}).get("size_px") for path in labelled}
        if sizes == {crop_size_px}:
            found[component_dir.name] = component_dir / DATASET_DIR
    return found


def prior_for(workspace_root: Path, recipe: Recipe, limit_mm: float) -> tuple[PriorVersion | None, bool, str]:
    """The prior version `recipe`'s own models may start from (None, and why not, when there is none
    for it: none trained, one trained on the recipe's own data, another network or crop size), whether
    it may also servo with it (its estimate for a component it never saw is inside `limit_mm`), and why."""
    try:
        current = load_prior(workspace_root).current
    except DatasetError as exc:
        return None, False, str(exc)
    if current is None:
        return None, False, "no prior in this workspace (`cell prior` trains one on the components configured here)"
    training = recipe.training
    if recipe.name in current.components:
        return None, False, f"the prior v{current.version} trained on {recipe.name}'s own data"
    if (current.architecture, current.input_px, current.crop_size_px) != (training.architecture, training.input_px, recipe.servo.crop_size_px):
        return None, False, (f"the prior v{current.version} is a {current.architecture} at {current.input_px} px on {current.crop_size_px} "
                             f"px crops; {recipe.name} asks for a {training.architecture} at {training.input_px} px on "
                             f"{recipe.servo.crop_size_px} px")
    estimate = current.estimate_mm(recipe)
    if estimate is None:
        return current, False, f"the prior v{current.version} trained on one component: nothing estimates its error on another"
    if estimate > limit_mm:
        return current, False, (f"the prior v{current.version}'s estimate for a new component, {estimate:.3f} mm, exceeds the "
                                f"provisional limit {limit_mm:.3f} mm")
    return current, True, f"the prior v{current.version} (on {', '.join(current.components)}): estimated {estimate:.3f} mm for a component it never saw"


def prior_checkpoint(workspace_root: Path, version: PriorVersion) -> Path:
    return prior_dir(workspace_root) / version.model


def as_state(version: PriorVersion, model: str, estimate_mm: float | None, servoes: bool) -> dict[str, Any]:
    """What a component's servo state keeps of the prior its own models start from (and it servoes with, if `servoes`)."""
    return {"version": version.version, "model": model, "estimate_mm": None if estimate_mm is None else round(estimate_mm, 5),
            "components": version.components, "servoes": servoes}

