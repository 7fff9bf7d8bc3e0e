"""Component recipes: what an automation engineer writes for a new component (YAML, mm)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from core.config_loading import StrictModel, load_model
from core.errors import ConfigError

PositiveMm = Annotated[float, Field(gt=0)]
PositiveNewtons = Annotated[float, Field(gt=0)]
PositiveMinutes = Annotated[float, Field(gt=0)]
LearningRate = Annotated[float, Field(gt=0, lt=1)]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Color = tuple[Annotated[float, Field(ge=0, le=1)], Annotated[float, Field(ge=0, le=1)], Annotated[float, Field(ge=0, le=1)]]


class Body(StrictModel):
    """The plastic or metal body the gripper holds; its bottom face centre is the component origin."""

    shape: Literal["box", "cylinder"]
    size_mm: tuple[PositiveMm, PositiveMm, PositiveMm] = Field(
        description="box: x, y, height; cylinder: diameter, diameter, height"
    )
    color: Color = (0.1, 0.1, 0.1)
    grip_axis: Literal["x", "y"] | None = Field(None, description=(
        "the body axis the fingers close along (x: they hold the faces at +-x); a lead may not leave the body through "
        "a face the fingers hold (none: across the narrower side, y where the two are equal)"))

    @model_validator(mode="after")
    def _cylinder_is_round(self) -> Body:
        if self.shape == "cylinder" and not math.isclose(self.size_mm[0], self.size_mm[1]):
            raise ValueError("a cylinder body needs size_mm[0] == size_mm[1] (its diameter)")
        return self

    @property
    def gripped_axis(self) -> Literal["x", "y"]:
        """The axis the fingers close along."""
        if self.grip_axis is not None:
            return self.grip_axis
        return "x" if self.size_mm[0] < self.size_mm[1] else "y"

    @property
    def grip_width_mm(self) -> float:
        """Across the fingers."""
        return self.size_mm[0] if self.gripped_axis == "x" else self.size_mm[1]

    def exit_face(self, xy: Vec2) -> tuple[Literal["x", "y"], int] | None:
        """The side of a box body through which a lead standing at `xy`, outside the footprint, leaves it
        (axis and sign); None where `xy` lies under the body or off one of its corners."""
        half_x, half_y = self.size_mm[0] / 2, self.size_mm[1] / 2
        out_x, out_y = abs(xy[0]) > half_x, abs(xy[1]) > half_y
        if out_x == out_y:
            return None
        return ("x", 1 if xy[0] > 0 else -1) if out_x else ("y", 1 if xy[1] > 0 else -1)

    def contains_xy(self, xy: Vec2) -> bool:
        x, y = xy
        if self.shape == "cylinder":
            return math.hypot(x, y) <= self.size_mm[0] / 2
        return abs(x) <= self.size_mm[0] / 2 and abs(y) <= self.size_mm[1] / 2


class Pin(StrictModel):
    """One lead or pin and the plated hole it goes into (hole pattern = pin pattern, nominally)."""

    position_mm: Vec2 = Field(description="in the component frame, from the body's bottom centre")
    shape: Literal["round", "square"]
    size_mm: PositiveMm = Field(description="round: diameter; square: side")
    length_mm: PositiveMm = Field(description="how far the pin reaches below the body")
    hole_diameter_mm: PositiveMm
    pad_diameter_mm: PositiveMm
    exit_height_mm: PositiveMm | None = Field(None, description=(
        "a lead that leaves the body at its side (a DIP's): how far above the body's bottom it leaves; it runs "
        "straight out to position_mm, its shoulder, and bends down there (none: it comes out of the body's bottom)"))

    @property
    def envelope_radius_mm(self) -> float:
        """Radius of the smallest circle around the pin's cross-section."""
        return self.size_mm / 2 if self.shape == "round" else self.size_mm / math.sqrt(2)

    @property
    def clearance_diameter_mm(self) -> float:
        """Diameter of the disc of pin offsets that fit the hole."""
        return self.hole_diameter_mm - 2 * self.envelope_radius_mm

    @model_validator(mode="after")
    def _fits(self) -> Pin:
        if self.clearance_diameter_mm <= 0:
            raise ValueError(
                f"hole_diameter_mm {self.hole_diameter_mm} is too small for a {self.shape} pin of "
                f"{self.size_mm} mm (needs more than {2 * self.envelope_radius_mm:.3f} mm)"
            )
        if self.pad_diameter_mm <= self.hole_diameter_mm:
            raise ValueError(f"pad_diameter_mm {self.pad_diameter_mm} must exceed hole_diameter_mm {self.hole_diameter_mm}")
        return self


class Feeder(StrictModel):
    pick_position_mm: Vec3 = Field(description="TCP position that grasps the part, in the cell frame")
    yaw_deg: float = 0.0
    approach_height_mm: PositiveMm = 30.0


class Target(StrictModel):
    board_position_mm: Vec2 = Field(description="component origin on the PCB, in the board frame")
    board_rotation_deg: float = 0.0
    insertion_direction: Vec3 = (0.0, 0.0, -1.0)
    hover_clearance_mm: PositiveMm = Field(0.5, description="pin tips above the board before an attempt")

    @field_validator("insertion_direction")
    @classmethod
    def _unit(cls, value: Vec3) -> Vec3:
        norm = float(np.linalg.norm(value))
        if norm < 1e-9:
            raise ValueError("insertion_direction must not be the zero vector")
        return (value[0] / norm, value[1] / norm, value[2] / norm)


class SpiralSearch(StrictModel):
    tolerance_mm: PositiveMm = 0.1
    search_radius_mm: PositiveMm = 1.5
    probe_depth_mm: PositiveMm = 1.0
    force_threshold_n: PositiveNewtons = 5.0
    servoed_budget_sigmas: Annotated[float | None, Field(gt=0, description=(
        "after servoing, search only out to this many of the model's in-plane held-out errors (at least one "
        "spiral tolerance) around where servoing aimed: a part that does not go in there is rejected as one "
        "that cannot (its leads bent beyond the clearance) instead of searching the whole radius (none: always "
        "the whole radius)"))] = 6.0
    servoed_fine_sigmas: Annotated[float | None, Field(gt=0, description=(
        "after servoing, first search at half the spiral tolerance out to this many of the model's in-plane "
        "held-out errors: the thin success region that bent leads leave lies near where servoing aimed, and a "
        "pattern of the full tolerance can step over it (none: no finer first pass)"))] = 2.0
    peak_margin_n: Annotated[float | None, Field(gt=0, description=(
        "a stub's peak force stays within this of force_threshold_n for this component, where the cell's "
        "probe.peak_margin_n would load one lead past its buckling load (long thin leads; none: the cell's)"))] = None


class Grasp(StrictModel):
    max_retries: Annotated[int, Field(ge=0, le=20)] = 2


class Servo(StrictModel):
    """Learned visual servoing; stays off until a validated model exists for this component."""

    n_iters: Annotated[int, Field(ge=1, le=20)] = 3
    crop_size_px: Annotated[int, Field(ge=16, le=1024)] = 128
    crop_span_mm: PositiveMm = 5.0
    max_correction_mm: PositiveMm = 2.0
    mode: Annotated[Literal["stop_and_go", "continuous"], Field(description="continuous: captures while the arm moves, each applied to the arm's pose at its exposure (the default: faster and as accurate on every component, measured with cell evaluate); stop_and_go: the arm comes to rest for every capture (the paper's Algorithm 1)")] = "continuous"
    stop_sigmas: Annotated[float | None, Field(gt=0, description="stop servoing once the predicted correction plus this many of the model's held-out errors lies inside the clearance radius, where the spiral's first point inserts (none: always n_iters)")] = 3.0
    crop_pin: Annotated[int | None, Field(ge=0, description="centre the crops on this pin's hole instead of the component's origin (an index into pins): along a row of like pins a view of the middle looks the same shifted half a pitch either way, a view of an end pin does not (none: the origin)")] = None


class Collection(StrictModel):
    """Self-supervised data collection after each successful insertion."""

    insertions: Annotated[int, Field(ge=2)] = 10
    samples_per_insertion: Annotated[int, Field(ge=1)] = 100
    max_inplane_offset_mm: PositiveMm = 1.0
    max_axial_offset_mm: PositiveMm = 1.0
    more_insertions: Annotated[int, Field(ge=1)] = 5
    refine_center: bool = True  # probe the success region's extent and label from its centre
    mode: Literal["stop_and_go", "in_motion"] = Field(default="stop_and_go", description=(
        "stop_and_go: the arm comes to rest at each sample and the cameras expose after its ring-down; in_motion: the "
        "arm sweeps through the samples without stopping, the cameras exposing one frame after another, each labelled "
        "from the arm's reported pose at the middle of its exposure (a backend that cannot capture while it moves, or "
        "cameras that report no exposure time, collect stop and go)"))
    max_blur_mm: PositiveMm = Field(default=0.02, description=(
        "in_motion: the most the tool may move during one exposure; the sweep goes at this over the longest exposure "
        "(at most the fine speed), and a frame that moved further is dropped"))
    max_pose_error_mm: PositiveMm = Field(default=0.005, description=(
        "in_motion: the most a label may be off for not knowing exactly when the arm was where it reported (the sweep "
        "goes no faster than this over the cell's motion.pose_clock_uncertainty_s)"))
    refine_steps: Annotated[int, Field(ge=1, le=12, description=(
        "bisections placing each edge of the centre refinement's second and third chords (each edge to within the "
        "insertion tolerance / 2^steps)"))] = 4
    refine_first_steps: Annotated[int, Field(ge=0, le=12, description=(
        "bisections placing each edge of the first chord, through the spiral's success point: its midpoint only "
        "brings the second chord near the centre, and the third chord measures that direction again"))] = 1


class Training(StrictModel):
    architecture: Literal["resnet18", "resnet50", "smallcnn", "keypoints"] = "smallcnn"
    weights: Literal["none", "imagenet"] = "none"
    input_px: Annotated[int | None, Field(ge=32, description="the network's input size, the crops scaled to it (none: the crop size)")] = 48
    ensemble_members: Annotated[int, Field(ge=1, le=8, description="networks a training on the full collection trains from different seeds, one after the other, each within max_minutes, served as the mean of their outputs; the gate judges the ensemble's held-out error (an early training trains one)")] = 2
    learning_rate: LearningRate = 1e-3
    weight_decay: Annotated[float, Field(ge=0, description="AdamW's decoupled weight decay (0: plain Adam)")] = 0.0
    batch_size: Annotated[int, Field(ge=1)] = 32
    shift_augment_mm: Annotated[float, Field(ge=0, description="each training crop's whole picture shifted by up to this much along each axis, which keeps its label (the pins' offset from their holes) and takes away where in the crop they sit, which a board placed elsewhere in its fixture moves (0.5: over 3 std of a tooling-pin fixture's 0.15 mm, configs/cells/tolerances/published.yaml; with the 0.12 mm this replaced, the LED's servoing left a board placed at twice that scatter up to 0.35 mm off, docs/learning.md)")] = 0.5
    max_epochs: Annotated[int, Field(ge=1)] = 30
    keep_epoch: Annotated[Literal["best", "last"], Field(description=(
        "last: the schedule's last epoch, whose held-out figure the held-out insertions chose nothing for; best: the epoch "
        "with the lowest held-out error, whose figure, a minimum over the epochs, flatters it (docs/learning.md)"))] = "last"
    patience: Annotated[int | None, Field(ge=1, description="stop after this many epochs without a better held-out error, counted in the second half of the schedule (none: run the schedule out; with the cosine decay the best epochs come last)")] = None
    validation_insertions: Annotated[int, Field(ge=1)] = 2
    max_minutes: Annotated[PositiveMinutes, Field(description="each network's budget of wall time; its cosine schedule spans the epochs that fit, measured from the first (5: about four times the default schedule alone on a 2-core CPU, 70-90 s, so that a training sharing its controller still runs its schedule out; a longer one would miss the 5 minutes a new component is given to configure itself anyway)")] = 5.0
    seed: Annotated[int, Field(ge=0)] = 0
    rmse_threshold_mm: PositiveMm = 0.05
    final_confidence: Annotated[float | None, Field(ge=0.5, lt=1.0, description="a model is final when its error is within rmse_threshold_mm with this confidence: an upper bound over its held-out insertions, then over those with the insertions collected since it trained, or over its servoed insertions' first-point hits (core/error_estimate.py), each bound at 1 - (1 - this) / 2 so that the two looks at held-out insertions together keep it; none: the held-out figure alone")] = 0.9
    provisional_rmse_mm: Annotated[float | None, Field(gt=0, description="servo provisionally below this held-out error (default: four spiral pitches, at most half the search radius)")] = None
    continue_epochs: Annotated[int | None, Field(ge=1, description="a training on the full collection starts from the early model in use and runs this many epochs, at most max_epochs (none: from scratch, max_epochs)")] = None
    provisional_insertions: Annotated[int | None, Field(ge=2, description="train a first model after this many insertions, one held out, that can only servo provisionally (none, or not below collection.insertions: the first training waits for collection.insertions)")] = 3


class Monitor(StrictModel):
    """When the servoing model no longer fits the cell (drift), judged over the last `window`
    servoed insertions: too few inserted at the first spiral point, compared with what the
    model's validation error predicts, or servoed positions too far from where the spiral found
    the hole."""

    window: Annotated[int, Field(ge=2)] = 10
    min_observations: Annotated[int, Field(ge=1)] = 5
    min_first_point_ratio: Annotated[float, Field(ge=0, le=1)] = 0.6  # of the predicted first-point rate (0: off)
    max_mean_offset_mm: PositiveMm | None = None  # default: a quarter of the insertion tolerance
    recollect_insertions: Annotated[int, Field(ge=1)] = 5

    @model_validator(mode="after")
    def _window_holds_enough(self) -> Monitor:
        if self.min_observations > self.window:
            raise ValueError(f"min_observations {self.min_observations} exceeds window {self.window}")
        return self


class Recipe(StrictModel):
    name: Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_-]*$")]
    description: str = ""
    body: Body
    pins: Annotated[list[Pin], Field(min_length=1)]
    feeder: Feeder
    target: Target
    spiral: SpiralSearch = SpiralSearch()
    grasp: Grasp = Grasp()
    servo: Servo = Servo()
    collection: Collection = Collection()
    training: Training = Training()
    monitor: Monitor = Monitor()

    @model_validator(mode="after")
    def _a_bound_needs_two_held_out_insertions(self) -> Recipe:
        training = self.training
        if training.final_confidence is not None and training.validation_insertions < 2:
            raise ValueError(f"training.final_confidence {training.final_confidence} needs training.validation_insertions of at "
                             "least 2 (one held-out insertion bounds nothing, so no model would ever be final); set "
                             "validation_insertions: 2, or final_confidence: null to judge the held-out figure alone")
        return self

    @model_validator(mode="after")
    def _geometry_is_possible(self) -> Recipe:
        for index, pin in enumerate(self.pins):
            self._check_lead_exit(index, pin)
        for i, a in enumerate(self.pins):
            for j in range(i + 1, len(self.pins)):
                b = self.pins[j]
                distance = math.dist(a.position_mm, b.position_mm)
                if distance < (a.pad_diameter_mm + b.pad_diameter_mm) / 2:
                    raise ValueError(
                        f"pins[{i}] and pins[{j}] are {distance:.3f} mm apart: their pads "
                        f"({a.pad_diameter_mm} and {b.pad_diameter_mm} mm) overlap"
                    )
        if self.servo.crop_pin is not None and self.servo.crop_pin >= len(self.pins):
            raise ValueError(f"servo.crop_pin {self.servo.crop_pin}: there are only {len(self.pins)} pins (0 to {len(self.pins) - 1})")
        if self.collection.insertions <= self.training.validation_insertions:
            raise ValueError(
                f"collection.insertions ({self.collection.insertions}) must exceed "
                f"training.validation_insertions ({self.training.validation_insertions})"
            )
        if self.spiral.tolerance_mm > self.insertion_tolerance_mm + 1e-9:
            raise ValueError(
                f"spiral.tolerance_mm {self.spiral.tolerance_mm} exceeds the component's insertion "
                f"tolerance {self.insertion_tolerance_mm:.3f} mm: the search could step over the hole"
            )
        return self

    def _check_lead_exit(self, index: int, pin: Pin) -> None:
        body, where = self.body, f"pins[{index}] at ({pin.position_mm[0]:g}, {pin.position_mm[1]:g}) mm"
        if body.contains_xy(pin.position_mm):
            if pin.exit_height_mm is not None:
                raise ValueError(f"{where} lies under the body, so its lead leaves through the bottom: "
                                 f"pins[{index}].exit_height_mm is for a lead that leaves at a side; remove it")
            return
        if pin.exit_height_mm is None:
            raise ValueError(f"{where} lies outside the body footprint; a lead that leaves the body at a side (a DIP's) "
                             f"needs pins[{index}].exit_height_mm, how far above the body's bottom it leaves")
        if body.shape == "cylinder":
            raise ValueError(f"{where}: leads that leave a cylinder body at its side are not supported; describe the body as a box")
        if pin.exit_height_mm >= body.size_mm[2]:
            raise ValueError(f"pins[{index}].exit_height_mm {pin.exit_height_mm:g} must be below the body's height "
                             f"({body.size_mm[2]:g} mm)")
        face = body.exit_face(pin.position_mm)
        if face is None:
            raise ValueError(f"{where} lies off a corner of the body: a lead leaves through one side, so it must stand "
                             "within the body's extent along the other axis")
        axis, sign = face
        if axis == body.gripped_axis:
            other = "y" if axis == "x" else "x"
            raise ValueError(f"{where} leaves the body through its {'+' if sign > 0 else '-'}{axis} side, where the fingers "
                             f"hold it (they close along {axis}); set body.grip_axis: {other}")

    @property
    def insertion_tolerance_mm(self) -> float:
        """Diameter of the disc of in-plane offsets at which every pin fits its hole."""
        return min(pin.clearance_diameter_mm for pin in self.pins)

    @property
    def pin_length_mm(self) -> float:
        return max(pin.length_mm for pin in self.pins)

    def appearance_hash(self) -> str:
        """Changes when anything that shapes the crops changes (part, footprint, crop parameters)."""
        import hashlib
        import json

        # a field added later enters only where it is set, so that the datasets of recipes without it stay theirs
        relevant: dict[str, object] = {
            "body": self.body.model_dump(exclude=None if self.body.grip_axis is not None else {"grip_axis"}),
            "pins": [pin.model_dump(exclude=None if pin.exit_height_mm is not None else {"exit_height_mm"}) for pin in self.pins],
            "target": self.target.model_dump(), "crop": [self.servo.crop_size_px, self.servo.crop_span_mm],
        }
        if self.servo.crop_pin is not None:
            relevant["crop_pin"] = self.servo.crop_pin
        return hashlib.sha256(json.dumps(relevant, sort_keys=True).encode()).hexdigest()[:16]


def load_recipe(path: Path) -> Recipe:
    return load_model(path, Recipe)


def pad_centres_on_board(recipe: Recipe) -> list[tuple[float, float]]:
    yaw = math.radians(recipe.target.board_rotation_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    bx, by = recipe.target.board_position_mm
    return [(bx + c * x - s * y, by + s * x + c * y) for x, y in (pin.position_mm for pin in recipe.pins)]


def check_board_layout(recipes: dict[Path, Recipe]) -> None:
    """Components that share a board must not put pads on top of each other."""
    items = list(recipes.items())
    for i, (path_a, a) in enumerate(items):
        for path_b, b in items[i + 1 :]:
            if a.name == b.name:
                raise ConfigError(path_b, "name", f"component name '{b.name}' is also used by {path_a}")
            for pin_a, centre_a in zip(a.pins, pad_centres_on_board(a), strict=True):
                for pin_b, centre_b in zip(b.pins, pad_centres_on_board(b), strict=True):
                    if math.dist(centre_a, centre_b) < (pin_a.pad_diameter_mm + pin_b.pad_diameter_mm) / 2:
                        raise ConfigError(
                            path_b, "target.board_position_mm",
                            f"a pad of '{b.name}' at {centre_b[0]:.2f}, {centre_b[1]:.2f} mm overlaps a pad of "
                            f"'{a.name}' ({path_a}) on the board",
                        )
