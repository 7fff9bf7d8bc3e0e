"""Training, early stopping, checkpoints and their refusal, on a tiny synthetic dataset."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.dataset import CropParameters, Dataset, DatasetError
from core.errors import ModelError
from core.recipe import Training
from core.training import CHECKPOINT, TrainConfig
from models.data import split_by_insertion
from models.inference import ServoModel
from models.regressor import build_regressor
from models.train import train

SIZE = 64
CROP = {"size_px": SIZE, "span_mm": 5.0}


def synthetic_dataset(root: Path, insertions: int = 4, samples: int = 12, seed: int = 0, random_labels: bool = False) -> Dataset:
    """A bright bar whose horizontal position encodes y (as pins move across a hole)."""
    rng = np.random.default_rng(seed)
    dataset = Dataset(root).open()
    for _ in range(insertions):
        pending = dataset.begin({"crop": CROP, "label_origin_mm": [0, 0, 0], "cameras": {}})
        for i in range(samples):
            y = float(rng.uniform(-0.2, 0.2))
            image = np.zeros((SIZE, SIZE, 3), dtype=np.uint8)
            x = int(round(SIZE / 2 + y * SIZE))
            image[:, max(0, x - 1) : x + 2] = 220
            label = float(rng.uniform(-0.2, 0.2)) if random_labels else y
            pending.add(i, "cam", image, y=label, q_mm=label * 5.0, offset_mm=np.zeros(3), capture={})
        pending.commit()
    return dataset


def config(**changes: object) -> TrainConfig:
    base = TrainConfig(component="test", recipe_hash="abc", crop=CropParameters(SIZE, 5.0), training=Training())
    return base.adjusted(**{"input_px": SIZE // 2, "max_epochs": 2, "batch_size": 8, "validation_insertions": 1, "threads": 1, "ensemble_members": 1, **changes})


def test_split_is_by_whole_insertion_and_seeded() -> None:
    split = split_by_insertion(list(range(10)), 2, seed=3)
    assert len(split.validation_ids) == 2 and not set(split.validation_ids) & set(split.train_ids)
    assert sorted(split.validation_ids + split.train_ids) == list(range(10))
    assert split == split_by_insertion(list(range(10)), 2, seed=3)
    with pytest.raises(DatasetError, match="needs at least 3"):
        split_by_insertion([0, 1], 2, seed=0)


def test_training_writes_a_checkpoint_that_loads_and_predicts(tmp_path: Path) -> None:
    dataset = synthetic_dataset(tmp_path / "dataset")
    metadata = train(dataset.root, tmp_path / "model", config())
    assert metadata["epochs_run"] == 2 and metadata["crop"] == CROP
    assert len(metadata["validation_insertions"]) == 1
    assert not set(metadata["validation_insertions"]) & set(metadata["train_insertions"])
    assert metadata["val_rmse_mm"] == pytest.approx(metadata["val_rmse_y"] * 5.0)
    model = ServoModel.load(tmp_path / "model" / CHECKPOINT, CropParameters(**CROP), "abc")
    y = model.predict([np.zeros((SIZE, SIZE, 3), dtype=np.uint8)] * 2)
    assert y.shape == (2,) and np.all(np.isfinite(y))


def test_early_stopping_ends_training_when_validation_stops_improving(tmp_path: Path) -> None:
    dataset = synthetic_dataset(tmp_path / "dataset", random_labels=True)
    metadata = train(dataset.root, tmp_path / "model", config(max_epochs=16, patience=1, learning_rate=3e-3))
    assert metadata["stop_reason"] == "early_stopping"
    assert 8 <= metadata["epochs_run"] < 16, "not before half the planned schedule, while the learning rate is high"
    history = [h["val_rmse_y"] for h in json.loads((tmp_path / "model" / "metrics.json").read_text())["history"]]
    assert history[-1] >= min(history[:-1]), "it stopped on an epoch without improvement"


@pytest.mark.parametrize("keep", ["last", "best"])
def test_the_kept_epoch_is_the_last_unless_the_best_is_asked_for_and_its_figure_is_that_epochs(tmp_path: Path, keep: str) -> None:
    dataset = synthetic_dataset(tmp_path / "dataset", random_labels=True)
    metadata = train(dataset.root, tmp_path / "model", config(max_epochs=6, learning_rate=3e-3, keep_epoch=keep))
    history = json.loads((tmp_path / "model" / "metrics.json").read_text())["history"]
    errors = [entry["val_rmse_y"] for entry in history]
    kept = len(errors) - 1 if keep == "last" else int(np.argmin(errors))
    assert metadata["best_epoch"] == history[kept]["epoch"] and metadata["val_rmse_y"] == pytest.approx(errors[kept])
    model = ServoModel.load(tmp_path / "model" / CHECKPOINT, CropParameters(**CROP), "abc")
    held_out = [s for s in dataset.samples() if s.insertion in metadata["validation_insertions"]]
    crops = [cv2.cvtColor(cv2.imread(str(dataset.root / s.image)), cv2.COLOR_BGR2RGB) for s in held_out]
    served = np.sqrt(np.mean((model.predict(crops) - np.array([s.y for s in held_out])) ** 2))
    assert served == pytest.approx(errors[kept], rel=1e-4), "the figure is the served weights' own"


def test_bad_model_files_are_refused_clearly(tmp_path: Path) -> None:
    crop = CropParameters(**CROP)
    with pytest.raises(ModelError, match="model file not found"):
        ServoModel.load(tmp_path / "missing.pt", crop, "abc")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match="not a readable servocell model"):
        ServoModel.load(corrupt, crop, "abc")
    dataset = synthetic_dataset(tmp_path / "dataset", insertions=2, samples=4)
    train(dataset.root, tmp_path / "model", config(max_epochs=1))
    with pytest.raises(ModelError, match="trained on crops .* the recipe asks for"):
        ServoModel.load(tmp_path / "model" / CHECKPOINT, CropParameters(size_px=128, span_mm=5.0), "abc")


def test_imagenet_weights_missing_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    with pytest.raises(ModelError, match="ImageNet weights for resnet18 are not on this machine"):
        build_regressor("resnet18", "imagenet")


def test_the_small_cnn_learns_from_crops_scaled_to_its_input_and_serves_them_the_same_way(tmp_path: Path) -> None:
    dataset = synthetic_dataset(tmp_path / "dataset", insertions=4, samples=24, seed=1)
    metadata = train(dataset.root, tmp_path / "model", config(architecture="smallcnn", input_px=SIZE // 2, max_epochs=12,
                                                              learning_rate=3e-3, augment=False))
    assert metadata["architecture"] == "smallcnn" and metadata["input_px"] == SIZE // 2 and metadata["trained_on"] == "cpu"
    assert metadata["val_rmse_y"] < 0.08, "learns where the bar is (labels spread +-0.2, std 0.115)"
    model = ServoModel.load(tmp_path / "model" / CHECKPOINT, CropParameters(**CROP), "abc")
    crops = [np.zeros((SIZE, SIZE, 3), dtype=np.uint8) for _ in range(2)]
    for crop, y in zip(crops, (-0.15, 0.15), strict=True):
        x = int(round(SIZE / 2 + y * SIZE))
        crop[:, x - 1 : x + 2] = 220
    left, right = model.predict(crops)
    assert left < 0 < right, "the served model takes full-size crops and scales them as in training"


def test_a_warm_start_loads_the_other_models_weights_and_refuses_another_network(tmp_path: Path) -> None:
    dataset = synthetic_dataset(tmp_path / "dataset", insertions=3, samples=8)
    train(dataset.root, tmp_path / "shared", config(architecture="smallcnn", max_epochs=1))
    warm = train(dataset.root, tmp_path / "warm", config(architecture="smallcnn", max_epochs=1, init_from=str(tmp_path / "shared" / CHECKPOINT)))
    cold = train(dataset.root, tmp_path / "cold", config(architecture="smallcnn", max_epochs=1))
    assert warm["init_from"] == str(tmp_path / "shared" / CHECKPOINT) and cold["init_from"] is None
    assert warm["val_rmse_y"] != cold["val_rmse_y"], "the warm start began from the shared weights, not from the seed's"
    with pytest.raises(ModelError, match="a smallcnn at 32 px cannot start a resnet18 at 32 px"):
        train(dataset.root, tmp_path / "wrong", config(architecture="resnet18", max_epochs=1, init_from=str(tmp_path / "shared" / CHECKPOINT)))


def test_an_ensemble_trains_each_network_apart_and_serves_their_mean(tmp_path: Path) -> None:
    import torch

    from models.regressor import Ensemble

    dataset = synthetic_dataset(tmp_path / "dataset", insertions=4, samples=24, seed=1)
    metadata = train(dataset.root, tmp_path / "model", config(architecture="smallcnn", input_px=SIZE // 2, max_epochs=3,
                                                              ensemble_members=2))
    history = json.loads((tmp_path / "model" / "metrics.json").read_text())["history"]
    assert metadata["ensemble_members"] == 2 and metadata["epochs_run"] == 6
    assert [entry["member"] for entry in history] == [0, 0, 0, 1, 1, 1]
    assert len(metadata["member_val_rmse_mm"]) == 2 and metadata["member_val_rmse_mm"][0] != metadata["member_val_rmse_mm"][1], \
        "two seeds, two networks"
    model = ServoModel.load(tmp_path / "model" / CHECKPOINT, CropParameters(**CROP), "abc")
    assert isinstance(model.network, Ensemble) and len(model.network.members) == 2
    crops = [np.random.default_rng(i).integers(0, 256, size=(SIZE, SIZE, 3), dtype=np.uint8) for i in range(3)]
    from models.regressor import to_input

    x = to_input(torch.from_numpy(np.stack(crops)), SIZE // 2)
    with torch.inference_mode():
        each = [member(x.contiguous(memory_format=torch.channels_last)).squeeze(1).double().numpy() * model.y_scale
                for member in model.network.members]
    assert np.allclose(model.predict(crops), (each[0] + each[1]) / 2, atol=1e-6)
    with pytest.raises(ModelError, match="an ensemble of 2 cannot start one of 1"):
        train(dataset.root, tmp_path / "warm", config(architecture="smallcnn", input_px=SIZE // 2, max_epochs=1,
                                                      init_from=str(tmp_path / "model" / CHECKPOINT)))


def test_a_network_that_did_not_learn_is_left_out_of_the_ensemble() -> None:
    from models.train import _Member, _members_that_learnt

    def member(val_rmse_y: float) -> _Member:
        return _Member({}, {"val_rmse_y": val_rmse_y, "epoch": 0}, [], "max_epochs")

    good, close, lost = member(0.0065), member(0.0070), member(0.0389)  # DSUB: 0.033 and 0.194 mm
    assert _members_that_learnt([good, lost]) == [good]
    assert _members_that_learnt([lost, good, close]) == [good, close]


def test_a_training_that_slows_down_still_ends_its_schedule_at_a_low_rate(tmp_path: Path) -> None:
    import time

    dataset = synthetic_dataset(tmp_path / "dataset", insertions=3, samples=8)

    def slower_after_the_first_epochs(entry: dict) -> None:
        if entry["epoch"] >= 1:
            time.sleep(0.4)  # the machine got busy: each epoch now takes far longer than the first

    metadata = train(dataset.root, tmp_path / "model", config(architecture="smallcnn", max_epochs=30, max_minutes=2.0 / 60,
                                                              learning_rate=1e-3), report=slower_after_the_first_epochs)
    history = json.loads((tmp_path / "model" / "metrics.json").read_text())["history"]
    assert metadata["epochs_run"] < 30 and metadata["stop_reason"] == "time_budget"
    assert history[-1]["learning_rate"] < 0.5e-3, f"the cosine was re-planned to end with the budget: {history[-1]}"


def test_training_and_serving_use_the_gpu_only_where_there_is_one() -> None:
    import torch

    from models.regressor import compute_device

    assert compute_device(cuda_available=False) == torch.device("cpu")
    assert compute_device(cuda_available=True) == torch.device("cuda")
    assert compute_device() == torch.device("cuda" if torch.cuda.is_available() else "cpu")


@pytest.mark.parametrize(("architecture", "input_px"), [pytest.param("smallcnn", 48, marks=pytest.mark.slow),  # 4-6 s
                                                      ("smallcnn", 64), ("keypoints", 48)])
def test_a_model_exported_to_onnx_predicts_what_torch_predicts(tmp_path: Path, architecture: str, input_px: int) -> None:
    pytest.importorskip("onnxruntime", reason="the onnx extra (installed with the test extra)")
    import torch

    from models.export import OnnxServoModel, export_onnx

    torch.manual_seed(0)
    network = build_regressor(architecture, "none", 1, input_px)  # type: ignore[arg-type]
    metadata = {"architecture": architecture, "input_px": input_px, "y_scale": 0.5}
    served = ServoModel(network, metadata, tmp_path / "model.pt")
    path = export_onnx(served, tmp_path / "model.onnx", crop_px=128)
    exported = OnnxServoModel(path, metadata)
    rng = np.random.default_rng(0)
    for batch in (1, 2, 3):
        crops = [rng.integers(0, 256, size=(128, 128, 3), dtype=np.uint8) for _ in range(batch)]
        y_torch, y_onnx = served.predict(crops), exported.predict(crops)
        assert y_onnx.shape == (batch,)
        assert float(np.max(np.abs(y_torch - y_onnx))) < 1e-4
    assert float(np.std(served.predict([rng.integers(0, 256, size=(128, 128, 3), dtype=np.uint8) for _ in range(4)]))) > 0, \
        "different crops, different predictions: the comparison is not of constants"


@pytest.mark.slow
def test_the_cell_serves_with_the_onnx_twin_only_when_it_predicts_what_torch_predicts(
    tmp_path: Path, trained_led: tuple[Path, Path],
) -> None:
    pytest.importorskip("onnxruntime", reason="the onnx extra (installed with the test extra)")
    import shutil

    import torch

    from core.recipe import load_recipe
    from core.servo_state import ServoState
    from models.export import OnnxServoModel, export_beside, export_onnx
    from models.loading import load_for_recipe

    recipe_path, trained = trained_led
    workspace = tmp_path / "ws"
    shutil.copytree(trained, workspace)
    recipe = load_recipe(recipe_path)
    checkpoint = workspace / "led" / ServoState.load(workspace / "led", recipe.collection.insertions).model  # type: ignore[operator]
    checkpoint.with_suffix(".onnx").unlink(missing_ok=True)
    assert isinstance(load_for_recipe(checkpoint, recipe), ServoModel), "no export beside it: torch"
    assert export_beside(checkpoint) == str(checkpoint.with_suffix(".onnx"))
    served = load_for_recipe(checkpoint, recipe)
    assert isinstance(served, OnnxServoModel)
    torch.manual_seed(1)
    stranger = ServoModel(build_regressor("smallcnn", "none"), served.metadata, tmp_path / "other.pt")
    export_onnx(stranger, checkpoint.with_suffix(".onnx"), recipe.servo.crop_size_px)  # not this model's twin
    assert isinstance(load_for_recipe(checkpoint, recipe), ServoModel), "a twin that disagrees is not used"


def test_an_extension_keeps_the_model_s_network_and_trains_only_the_others_on_its_held_out_split(tmp_path: Path) -> None:
    import torch

    from models.regressor import Ensemble

    dataset = synthetic_dataset(tmp_path / "dataset", insertions=4, samples=12, seed=2)
    single = train(dataset.root, tmp_path / "single", config(max_epochs=2))
    extended = train(dataset.root, tmp_path / "extended", config(max_epochs=2, ensemble_members=2,
                                                                 extend_from=str(tmp_path / "single" / CHECKPOINT)))
    assert extended["ensemble_members"] == 2 and extended["epochs_run"] == 2, "only the new network trained"
    assert extended["validation_insertions"] == single["validation_insertions"]
    assert extended["member_val_rmse_mm"][0] == pytest.approx(single["val_rmse_mm"]), "the kept network judged again, the same"
    assert extended["extended_from"] == str(tmp_path / "single" / CHECKPOINT)
    first = torch.load(tmp_path / "single" / CHECKPOINT, weights_only=True)["state_dict"]
    model = ServoModel.load(tmp_path / "extended" / CHECKPOINT, CropParameters(**CROP), "abc")
    assert isinstance(model.network, Ensemble)
    kept = model.network.members[0].state_dict()
    assert all(torch.equal(kept[key], value) for key, value in first.items())
    with pytest.raises(ModelError, match="already 2 networks"):
        train(dataset.root, tmp_path / "again", config(max_epochs=1, ensemble_members=2, extend_from=str(tmp_path / "extended" / CHECKPOINT)))


def test_the_shift_augmentation_moves_the_whole_picture_by_up_to_the_recipes_millimetres_in_crop_pixels() -> None:
    import torch

    from models.train import augment, augment_shift_px

    config = TrainConfig(component="led", recipe_hash="x", crop=CropParameters(128, 5.0), training=Training(shift_augment_mm=0.5))
    shift_px = augment_shift_px(config)
    assert shift_px == 13, "0.5 mm of a 5 mm crop at 128 px"
    image = np.zeros((1, 128, 128, 3), dtype=np.uint8)
    image[0, 64, 64] = 255  # one bright point: where it lands is the shift
    batch = torch.from_numpy(np.repeat(image, 400, axis=0))
    shifted = augment(batch, torch.Generator().manual_seed(0), shift_px).numpy()
    moved = []
    for picture in shifted:
        rows, cols = np.nonzero(picture[..., 0] > 128)
        assert len(rows) == 1, "the point is moved, not smeared or lost"
        moved.append((int(rows[0]) - 64, int(cols[0]) - 64))
    offsets = np.array(moved)
    assert np.abs(offsets).max() == shift_px, "up to the shift, never beyond"
    assert len({tuple(o) for o in offsets}) > 200, "shifts spread over the square, both axes"
