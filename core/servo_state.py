"""Per-component servoing state on disk: survives restarts, so a trained model is used at once."""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from core.error_estimate import Cluster, HeldOutEstimate, held_out_estimate, servoed_upper_mm
from core.errors import ModelError
from core.predictor import ModelLoader, Predictor
from core.recipe import Recipe
from core.training import CHECKPOINT, TrainConfig, TrainingOutcome, train_config_for
from core.workspace import SERVO_STATE_FILE, write_json_atomic

logger = logging.getLogger(__name__)

STATE_FILE = SERVO_STATE_FILE


PROVISIONAL = "provisional"  # servoing with a model inside the provisional limit; collecting and retraining
FINAL = "final"  # servoing with a model that passed `training.rmse_threshold_mm`


@dataclass
class ServoState:
    enabled: bool = False
    stage: str | None = None  # PROVISIONAL or FINAL while enabled
    model: str | None = None  # path relative to the component directory
    val_rmse_mm: float | None = None
    model_insertions: int | None = None  # what the model in use trained on (None: written before this was kept)
    required_insertions: int = 0
    trained_on_insertions: int = 0
    last_training_failed_at: int | None = None  # dataset size when training last crashed
    validation_from: int | None = None  # after drift: validate on insertions from this id on (the new ones)
    monitor: list[dict[str, Any]] = field(default_factory=list)  # the drift monitor's recent observations
    monitor_verdict: dict[str, Any] | None = None
    registered: dict[str, Any] | None = None  # the registry's version of the model in use (name, version, alias)
    model_networks: int | None = None  # the networks the model in use averages (None: written before this was kept)
    extension_tried: str | None = None  # the final model last extended towards the recipe's ensemble (done or not)
    servoed: dict[str, int] = field(default_factory=dict)  # the model in use's servoed insertions and first-point hits, all of them
    prior: dict[str, Any] | None = None  # the workspace's prior this component started from (core.prior.as_state), if any
    history: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def load(cls, component_dir: Path, default_required: int) -> ServoState:
        path = component_dir / STATE_FILE
        if not path.is_file():
            return cls(required_insertions=default_required)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            state = cls(**data)
        except (OSError, json.JSONDecodeError, TypeError) as exc:
            raise ValueError(f"{path}: unreadable servo state ({exc}); move it aside to start over") from None
        state.required_insertions = max(state.required_insertions, default_required)
        if state.enabled and state.stage is None:
            state.stage = FINAL  # written before stages existed: only a final model could be enabled
        return state

    def save(self, component_dir: Path) -> None:
        write_json_atomic(component_dir / STATE_FILE, asdict(self))


def provisional_limit_mm(recipe: Recipe) -> float:
    """The held-out error below which a model already pays: its servoed start lies within four
    spiral pitches of the hole, where the spiral (whose attempts grow as the square of the distance)
    finds it in a few dozen attempts rather than the hundreds a millimetre costs. Never above half
    the search radius, and never below the final threshold."""
    configured = recipe.training.provisional_rmse_mm
    if configured is not None:
        return configured
    derived = min(4 * recipe.spiral.tolerance_mm, recipe.spiral.search_radius_mm / 2)
    return max(derived, recipe.training.rmse_threshold_mm)


def is_early(recipe: Recipe, insertions: int) -> bool:
    """A training on fewer insertions than the recipe collects: one held out, provisional at most."""
    return insertions < recipe.collection.insertions


def early_training_insertions(recipe: Recipe) -> int | None:
    """Where a component the cell has not trained yet trains a first, provisional-only model (None: no such point)."""
    early = recipe.training.provisional_insertions
    return early if early is not None and is_early(recipe, early) else None


def next_training_at(state: ServoState, recipe: Recipe) -> int:
    """The dataset size at which the gate trains next: the early point for a component never trained
    (and not relearning after drift), else the insertions the state requires."""
    early = early_training_insertions(recipe)
    untrained = state.trained_on_insertions == 0 and (not state.enabled or servoing_with_prior(state)) and state.validation_from is None
    return early if early is not None and untrained and early < state.required_insertions else state.required_insertions


def training_config(state: ServoState, recipe: Recipe, component_dir: Path, insertions: int, whole_ensemble: bool = False) -> TrainConfig:
    """The gate's next training on `insertions`: one held out for an early training (it must be quick
    to pay), else the recipe's; one network, so that a final model servoes as soon as one network
    passes (the ensemble's other networks come after, `extension_config`), or with `whole_ensemble`
    (`cell train`, where nothing waits) all of them. A training on the full collection continues the
    early model in use (it learnt the component already) for `training.continue_epochs`, else starts
    from scratch."""
    early = is_early(recipe, insertions)
    config = train_config_for(recipe, state.validation_from, 1 if early else recipe.training.validation_insertions)
    if early or not whole_ensemble:
        config = config.adjusted(ensemble_members=1)
    epochs, model, model_insertions = recipe.training.continue_epochs, state.model, state.model_insertions
    prior = None if state.prior is None else component_dir / str(state.prior["model"])
    if (not early and epochs is not None and state.enabled and model is not None and model_insertions is not None
            and is_early(recipe, model_insertions) and not servoing_with_prior(state)):
        return config.adjusted(init_from=str(component_dir / model), max_epochs=min(epochs, recipe.training.max_epochs))
    if prior is not None and prior.is_file() and config.training.ensemble_members == 1:
        return config.adjusted(init_from=str(prior))  # fine-tuned from the prior: the component's own data, the prior's start
    return config


def servoing_with_prior(state: ServoState) -> bool:
    """The model in use is the workspace's prior (`core.prior`), not one trained on the component's data."""
    return state.enabled and state.prior is not None and state.model == state.prior.get("model")


def wants_extension(state: ServoState, recipe: Recipe) -> bool:
    """A final model in use with fewer networks than the recipe's ensemble, not extended yet."""
    return (state.enabled and state.stage == FINAL and state.model is not None and state.model_networks is not None
            and state.model_networks < recipe.training.ensemble_members and state.extension_tried != state.model)


def extension_config(state: ServoState, recipe: Recipe, component_dir: Path) -> TrainConfig:
    """The training that adds the recipe's other networks to the final model in use (judged on the
    insertions that model held out)."""
    assert state.model is not None
    return train_config_for(recipe).adjusted(extend_from=str(component_dir / state.model))


def training_reason(state: ServoState) -> str:
    """Why the training now ending was run, as the registry records it (read before the verdict)."""
    if state.validation_from is not None:
        drift: dict[str, Any] = next((entry for entry in reversed(state.history) if entry.get("event") == "drift_detected"), {})
        why = "; ".join(f"{key} {value}" for key, value in drift.items() if key in ("reason", "first_point_rate", "mean_offset_mm"))
        return f"retrained after drift (insertions from {state.validation_from} on{': ' + why if why else ''})"
    if servoing_with_prior(state):
        assert state.prior is not None
        return f"first model of the component (it servoed with the prior v{state.prior['version']} until now)"
    if state.enabled:
        return f"retrained on more data (replacing the {state.stage} model trained on {state.model_insertions} insertions)"
    return "first model of the component" if state.model is None else "retrained (servoing was off)"


HELD_OUT_LOOKS = 2  # the training's own held-out insertions, then those collected after it (`confirm_from_later`)


def look_confidence(recipe: Recipe) -> float | None:
    """The confidence of each of the gate's bounds: its two looks at a model's held-out error together
    err at most as often as `training.final_confidence` allows (Bonferroni). The servoed hits' bound
    uses it too, and charges every miss to the model."""
    confidence = recipe.training.final_confidence
    return None if confidence is None else 1.0 - (1.0 - confidence) / HELD_OUT_LOOKS


def held_out_of(metrics: dict[str, Any], recipe: Recipe) -> HeldOutEstimate | None:
    """The training's held-out error with its bound (None: a training from before the per-insertion
    figures were kept, or a recipe that gates on the figure alone)."""
    clusters = metrics.get("val_clusters")
    confidence = look_confidence(recipe)
    if not clusters or confidence is None:
        return None
    return held_out_estimate([Cluster.of(cluster) for cluster in clusters], confidence)


def why_final(val_rmse_mm: float, estimate: HeldOutEstimate | None, threshold_mm: float) -> tuple[bool, str]:
    """Whether a model on the full collection is final, and the reason in words."""
    if estimate is None:
        return val_rmse_mm <= threshold_mm, f"held-out RMSE {val_rmse_mm:.4f} mm {'<=' if val_rmse_mm <= threshold_mm else '>'} {threshold_mm} mm"
    if estimate.within(threshold_mm):
        return True, f"{estimate.describe()} <= {threshold_mm} mm"
    if val_rmse_mm <= threshold_mm:
        return False, f"{estimate.describe()}: within {threshold_mm} mm, but not with {estimate.confidence:.0%} confidence"
    return False, f"{estimate.describe()} > {threshold_mm} mm"


def _apply_training_result(
    state: ServoState, component_dir: Path, insertions: int, val_rmse_mm: float, recipe: Recipe, checkpoint: Path,
    estimate: HeldOutEstimate | None = None,
) -> str:
    """The gate's decision on a finished training: 'enabled' (final), 'provisional', 'kept' (a
    retrain no better than the provisional model in use) or 'more_data'. Updates `state`."""
    threshold, limit = recipe.training.rmse_threshold_mm, provisional_limit_mm(recipe)
    more_insertions = recipe.collection.more_insertions
    state.trained_on_insertions = insertions
    final_allowed = not is_early(recipe, insertions)  # an early model is validated on one insertion only
    confident, why = why_final(val_rmse_mm, estimate, threshold)
    if not final_allowed:
        why = f"an early model (trained before collection.insertions): {why}"
    entry = {"insertions": insertions, "val_rmse_mm": val_rmse_mm, "threshold_mm": threshold,
             "provisional_limit_mm": limit, "model": str(checkpoint), "why": why,
             **({} if estimate is None else {"estimate": estimate.as_dict()})}
    in_use = comparable_in_use_rmse(state, recipe)
    if final_allowed and confident and (in_use is None or state.stage != FINAL or val_rmse_mm <= in_use):
        _use(state, component_dir, checkpoint, val_rmse_mm, FINAL, insertions)
        state.history.append({"event": "servo_enabled", **entry})
        return "enabled"
    state.required_insertions = max(insertions + more_insertions, recipe.collection.insertions)
    if val_rmse_mm <= limit and (in_use is None or val_rmse_mm < in_use):
        _use(state, component_dir, checkpoint, val_rmse_mm, PROVISIONAL, insertions)
        state.history.append({"event": "servo_provisional", "required": state.required_insertions, **entry})
        return "provisional"
    if in_use is not None:
        state.history.append({"event": "model_kept", "in_use_val_rmse_mm": in_use, "required": state.required_insertions, **entry})
        return "kept"
    state.history.append({"event": "more_data_requested", "required": state.required_insertions, **entry})
    return "more_data"


def comparable_in_use_rmse(state: ServoState, recipe: Recipe) -> float | None:
    """The held-out error of the model in use, where a new model's can be held against it: not for
    an early model, whose figure comes from a single held-out insertion (a model on the full
    collection replaces it whenever it is inside the limit)."""
    if not state.enabled:
        return None
    early = state.model_insertions is not None and is_early(recipe, state.model_insertions)
    return None if early else state.val_rmse_mm


def _use(state: ServoState, component_dir: Path, checkpoint: Path, val_rmse_mm: float, stage: str, insertions: int) -> None:
    state.enabled, state.stage = True, stage
    state.val_rmse_mm, state.model_insertions = val_rmse_mm, insertions
    state.model = str(checkpoint.relative_to(component_dir))
    state.registered = None  # until the registry numbers this one
    state.extension_tried = None
    state.servoed = {}
    state.validation_from = None
    state.monitor, state.monitor_verdict = [], None


def count_servoed(state: ServoState, first_point: bool) -> None:
    state.servoed = {"insertions": state.servoed.get("insertions", 0) + 1,
                     "first_points": state.servoed.get("first_points", 0) + int(first_point)}


def confirmable(state: ServoState, recipe: Recipe) -> bool:
    """A provisional model on the full collection whose held-out figure is inside the threshold, but
    not with the recipe's confidence: its servoed insertions can still show that it is."""
    return (state.enabled and state.stage == PROVISIONAL and recipe.training.final_confidence is not None
            and state.model_insertions is not None and not is_early(recipe, state.model_insertions)
            and state.val_rmse_mm is not None and state.val_rmse_mm <= recipe.training.rmse_threshold_mm)


def confirm_from_servoing(state: ServoState, recipe: Recipe) -> dict[str, Any] | None:
    """The figures that make a confirmable model final from its servoed first-point hits, or None
    while they do not bound its error inside the threshold."""
    confidence, threshold = look_confidence(recipe), recipe.training.rmse_threshold_mm
    if confidence is None or not confirmable(state, recipe):
        return None
    n, hits = state.servoed.get("insertions", 0), state.servoed.get("first_points", 0)
    upper = servoed_upper_mm(hits, n, recipe.insertion_tolerance_mm / 2, confidence)
    if upper is None or upper > threshold:
        return None
    return {"servoed_insertions": n, "first_points": hits, "servoed_upper_mm": round(upper, 5), "confidence": confidence,
            "threshold_mm": threshold, "val_rmse_mm": state.val_rmse_mm,
            "why": f"{hits} of {n} servoed insertions at the first point: {confidence:.0%} upper bound {upper:.4f} mm "
                   f"<= {threshold} mm"}


def confirm_from_later(state: ServoState, recipe: Recipe, held_out: Sequence[Cluster], later: Sequence[Cluster]) -> tuple[dict[str, Any] | None, HeldOutEstimate | None]:
    """The figures that make a confirmable model final from its held-out insertions together with
    those collected since it trained (None while that bound is not inside the threshold), and the
    estimate they rest on (None without any insertion collected since)."""
    confidence, threshold = look_confidence(recipe), recipe.training.rmse_threshold_mm
    if confidence is None or not later or not held_out or not confirmable(state, recipe):
        return None, None
    estimate = held_out_estimate([*held_out, *later], confidence)
    since = len({cluster.insertion for cluster in later})
    if not estimate.within(threshold):
        return None, estimate
    return {"later_insertions": since, "estimate": estimate.as_dict(), "confidence": recipe.training.final_confidence,
            "threshold_mm": threshold, "val_rmse_mm": state.val_rmse_mm,
            "why": f"{estimate.describe()}, {since} of them collected after it trained, <= {threshold} mm"}, estimate


def make_final(state: ServoState, figures: dict[str, Any]) -> None:
    """The provisional model in use becomes final on its servoed evidence: the collection stops there."""
    state.stage = FINAL
    state.required_insertions = state.model_insertions or state.required_insertions
    state.history.append({"event": "servo_confirmed", "model": state.model, **figures})


def disable_for_drift(state: ServoState, insertions: int, recollect: int, verdict: dict[str, Any]) -> None:
    """Servoing off; collect `recollect` more insertions; validate the next model on those alone."""
    state.enabled, state.stage = False, None
    state.required_insertions = insertions + recollect
    state.validation_from = insertions
    state.monitor_verdict = verdict
    state.monitor = []
    state.history.append({"event": "drift_detected", "insertions": insertions, "required": state.required_insertions,
                          "model": state.model, **verdict})


def withdraw_provisional(state: ServoState, verdict: dict[str, Any]) -> None:
    """A provisional model whose servoed starts miss by more than the provisional limit does not pay:
    servoing off until the next training (not drift: no relearning, the collection goes on)."""
    state.history.append({"event": "provisional_withdrawn", "model": state.model, **verdict})
    state.enabled, state.stage = False, None
    state.monitor, state.monitor_verdict = [], verdict


@dataclass(frozen=True)
class GateDecision:
    """What became of a finished training: servoing on (with the loaded model), more data needed,
    the model refused when loaded, or the training itself failed."""

    outcome: Literal["enabled", "provisional", "kept", "more_data", "rejected", "failed", "extended", "not_extended"]
    insertions: int
    message: str
    predictor: Predictor | None = None
    figures: dict[str, Any] = field(default_factory=dict)


def judge_training(
    state: ServoState, component_dir: Path, recipe: Recipe, insertions: int, outcome: TrainingOutcome,
    load_model: ModelLoader,
) -> GateDecision:
    """The one place that turns a training result into servoing on or off; updates and saves `state`."""
    if not outcome.ok or outcome.metrics is None:
        state.last_training_failed_at = insertions
        state.history.append({"event": "training_failed", "insertions": insertions, "message": outcome.message})
        state.save(component_dir)
        return GateDecision("failed", insertions, outcome.message)
    rmse = float(outcome.metrics["val_rmse_mm"])
    threshold, limit = recipe.training.rmse_threshold_mm, provisional_limit_mm(recipe)
    checkpoint = outcome.model_dir / CHECKPOINT
    figures = {"insertions": insertions, "val_rmse_mm": rmse, "threshold_mm": threshold, "provisional_limit_mm": limit,
               "model_dir": str(outcome.model_dir)}
    predictor = None
    in_use = comparable_in_use_rmse(state, recipe)
    if rmse <= max(threshold, limit) and (in_use is None or rmse <= in_use):
        try:
            predictor = load_model(checkpoint, recipe)
        except ModelError as exc:
            state.last_training_failed_at = insertions
            state.history.append({"event": "model_rejected", "message": str(exc), **figures})
            state.save(component_dir)
            return GateDecision("rejected", insertions, str(exc), figures=figures)
    estimate = held_out_of(outcome.metrics, recipe)
    if estimate is not None:
        figures["val_rmse_upper_mm"], figures["confidence"] = estimate.upper_mm, estimate.confidence
    decision = _apply_training_result(state, component_dir, insertions, rmse, recipe, checkpoint, estimate)
    why = str(state.history[-1]["why"])
    figures["why"] = why
    if decision in ("enabled", "provisional"):
        state.model_networks = int(outcome.metrics.get("ensemble_members", 1))
    state.save(component_dir)
    if decision == "enabled":
        return GateDecision("enabled", insertions, why, predictor, figures)
    more = f"collecting up to {state.required_insertions} insertions"
    if decision == "provisional":
        return GateDecision("provisional", insertions,
                            f"{why}; <= provisional limit {limit:.3f} mm: servoing provisionally, {more}",
                            predictor, figures)
    if decision == "kept":
        return GateDecision("kept", insertions, f"validation RMSE {rmse:.4f} mm is no better than the model in use "
                                                f"({in_use:.4f} mm): keeping it, {more}", figures=figures)
    return GateDecision("more_data", insertions, f"{why}: {more}", figures=figures)


def judge_extension(state: ServoState, component_dir: Path, recipe: Recipe, outcome: TrainingOutcome,
                    load_model: ModelLoader) -> GateDecision:
    """An extension of the final model in use: it replaces that model when its held-out error (on the
    same insertions) is no worse; else, or when it failed, the model in use stays. Tried once per model."""
    extended, in_use, insertions = state.model, state.val_rmse_mm, state.model_insertions or 0
    state.extension_tried = extended
    if not outcome.ok or outcome.metrics is None:
        state.history.append({"event": "extension_failed", "model": extended, "message": outcome.message})
        state.save(component_dir)
        return GateDecision("not_extended", insertions, f"extending {extended} failed ({outcome.message}); it stays in use")
    rmse = float(outcome.metrics["val_rmse_mm"])
    networks = int(outcome.metrics.get("ensemble_members", 1))
    figures = {"insertions": insertions, "val_rmse_mm": rmse, "in_use_val_rmse_mm": in_use, "networks": networks,
               "model_dir": str(outcome.model_dir), "extended": extended}
    source = outcome.metrics.get("extended_from")
    if state.stage != FINAL or not state.enabled or extended is None or (source is not None and Path(source) != component_dir / extended):
        state.history.append({"event": "extension_dropped", **figures})
        state.save(component_dir)
        return GateDecision("not_extended", insertions, "servoing changed while the ensemble trained (drift, or another model "
                                                        "in use): the extension is dropped", figures=figures)
    if in_use is not None and rmse > in_use:
        state.history.append({"event": "extension_kept", **figures})
        state.save(component_dir)
        return GateDecision("not_extended", insertions, f"the {networks}-network ensemble's validation RMSE {rmse:.4f} mm is no "
                                                        f"better than the model in use ({in_use:.4f} mm), which stays", figures=figures)
    checkpoint = outcome.model_dir / CHECKPOINT
    try:
        predictor = load_model(checkpoint, recipe)
    except ModelError as exc:
        state.history.append({"event": "extension_rejected", "message": str(exc), **figures})
        state.save(component_dir)
        return GateDecision("not_extended", insertions, f"{exc}; the model in use stays", figures=figures)
    _use(state, component_dir, checkpoint, rmse, FINAL, insertions)
    state.model_networks, state.extension_tried = networks, state.model
    state.history.append({"event": "model_extended", **figures})
    state.save(component_dir)
    in_use_text = "" if in_use is None else f" (the model in use: {in_use:.4f} mm)"
    return GateDecision("extended", insertions, f"servoing with {networks} networks, validation RMSE {rmse:.4f} mm{in_use_text}",
                        predictor, figures)
