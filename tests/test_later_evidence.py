"""A model judged on the insertions collected after it trained: which those are, and its error on
each of their camera views, read from the dataset as committed."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.dataset import CropParameters, DatasetError
from core.later_evidence import insertion_clusters, unseen_insertions
from tests.learning_helpers import FixedModel, add_labelled_insertions, make_context
from tests.sim_helpers import sim_backend


def test_the_insertions_a_model_never_saw_are_those_neither_trained_nor_held_out() -> None:
    metrics = {"train_insertions": [0, 1, 2, 4], "validation_insertions": [3, 5]}
    assert unseen_insertions(metrics, [0, 1, 2, 3, 4, 5, 6, 9]) == [6, 9]
    assert unseen_insertions(metrics, [0, 1, 2, 3]) == []


def test_each_camera_view_of_a_later_insertion_is_a_cluster_of_the_models_errors(tmp_path: Path) -> None:
    _, recipe, plan = sim_backend("led")
    context = make_context(tmp_path, recipe, plan)
    ids = add_labelled_insertions(context, [(0.03, -0.01), (0.0, 0.02)], scatter_mm=0.0, samples=5)
    crop = CropParameters.of(recipe)
    clusters = insertion_clusters(FixedModel(0.0), context.dataset.root, crop, ids)
    assert [(c.insertion, c.crops) for c in clusters] == [(ids[0], 5), (ids[0], 5), (ids[1], 5), (ids[1], 5)]
    by_view = {(c.insertion, c.camera): c.mean_mm for c in clusters}
    left, right = list(context.crops)
    assert by_view[(ids[0], left)] == pytest.approx(0.03) and by_view[(ids[0], right)] == pytest.approx(-0.01)
    assert by_view[(ids[1], right)] == pytest.approx(0.02)
    assert all(c.mse_mm2 == pytest.approx(c.mean_mm**2) for c in clusters)
    shifted = insertion_clusters(FixedModel(0.01 / crop.span_mm), context.dataset.root, crop, ids[:1])
    assert shifted[0].mean_mm == pytest.approx(0.04), "the model's own output enters the error"
    with pytest.raises(DatasetError, match="not committed"):
        insertion_clusters(FixedModel(0.0), context.dataset.root, crop, [ids[-1] + 1])
