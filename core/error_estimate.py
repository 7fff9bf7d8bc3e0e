"""How much a model's held-out error says: an upper confidence bound, not just the figure.

Most of a model's error is shared by every sample an insertion's camera saw (its board, its lamp,
its bent leads: docs/learning.md, "What generalises across insertions"), so the held-out crops are
not independent draws. Each held-out insertion's camera is a cluster: the mean of its errors is
that cluster's bias, the rest its own scatter. With the biases drawn from N(0, b^2), the sum of k
clusters' squared biases is b^2 chi^2(k), so b^2 <= sum / chi^2_(1-confidence)(k) with that
confidence; the scatter, from hundreds of crops, is known far better (its own chi^2 bound over the crops). With one cluster, or from a single insertion, there is no bound (an early model is never
final anyway).

Servoed insertions add their own evidence: with a per-axis error s the first spiral point inserts
with probability 1 - exp(-c^2 / (2 s^2)) (`core.drift`); k first-point hits in n bound that
probability from below (Clopper-Pearson), and so s from above."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from scipy import stats


@dataclass(frozen=True)
class Cluster:
    """One held-out insertion seen by one camera: the mean and mean square of its errors (mm)."""

    insertion: int
    camera: str
    crops: int
    mean_mm: float
    mse_mm2: float

    @classmethod
    def of(cls, data: Mapping[str, Any]) -> Cluster:
        return cls(int(data["insertion"]), str(data["camera"]), int(data["crops"]), float(data["mean_mm"]), float(data["mse_mm2"]))

    def as_dict(self) -> dict[str, Any]:
        return {"insertion": self.insertion, "camera": self.camera, "crops": self.crops, "mean_mm": self.mean_mm, "mse_mm2": self.mse_mm2}


def clusters_of(views: Sequence[tuple[int, str]], errors_mm: Sequence[float]) -> list[Cluster]:
    """Errors (mm) grouped by the (insertion, camera) view each came from, in that order."""
    groups: dict[tuple[int, str], list[float]] = {}
    for view, error in zip(views, errors_mm, strict=True):
        groups.setdefault(view, []).append(float(error))
    clusters = []
    for (insertion, camera), values in sorted(groups.items()):
        mean = math.fsum(values) / len(values)
        clusters.append(Cluster(insertion, camera, len(values), mean, math.fsum(v * v for v in values) / len(values)))
    return clusters


@dataclass(frozen=True)
class HeldOutEstimate:
    rmse_mm: float
    upper_mm: float | None  # the upper bound at `confidence`; None from fewer than two clusters or one insertion
    confidence: float
    insertions: int
    clusters: int

    def within(self, threshold_mm: float) -> bool:
        """The error is at or below `threshold_mm` with this estimate's confidence."""
        return self.upper_mm is not None and self.upper_mm <= threshold_mm

    def describe(self) -> str:
        bound = "no bound from one insertion" if self.upper_mm is None else f"{self.confidence:.0%} upper bound {self.upper_mm:.4f} mm"
        return f"held-out RMSE {self.rmse_mm:.4f} mm ({bound}; {self.insertions} held-out insertions, {self.clusters} camera views)"

    def as_dict(self) -> dict[str, Any]:
        return {"rmse_mm": round(self.rmse_mm, 5), "upper_mm": None if self.upper_mm is None else round(self.upper_mm, 5),
                "confidence": self.confidence, "insertions": self.insertions, "clusters": self.clusters}


def held_out_estimate(clusters: Sequence[Cluster], confidence: float) -> HeldOutEstimate:
    """From each held-out insertion's camera views, weighted by their crops."""
    if not clusters:
        raise ValueError("no held-out insertions")
    if not 0.5 <= confidence < 1.0:
        raise ValueError(f"confidence {confidence} is not in [0.5, 1)")
    crops = sum(c.crops for c in clusters)
    mse = sum(c.mse_mm2 * c.crops for c in clusters) / crops
    insertions = len({c.insertion for c in clusters})
    upper = None
    if insertions >= 2 and len(clusters) >= 2:
        k = len(clusters)
        bias2 = sum(c.mean_mm**2 for c in clusters) / float(stats.chi2.ppf(1.0 - confidence, k))
        scatter2 = sum((c.mse_mm2 - c.mean_mm**2) * c.crops for c in clusters) / crops
        scatter2 *= (crops - k) / float(stats.chi2.ppf(1.0 - confidence, crops - k)) if crops > k else 1.0
        upper = max(math.sqrt(bias2 + scatter2), math.sqrt(mse))
    return HeldOutEstimate(math.sqrt(mse), upper, confidence, insertions, len(clusters))


def servoed_upper_mm(hits: int, servoed: int, clearance_mm: float, confidence: float) -> float | None:
    """An upper bound on the per-axis error of the servoed position from `hits` first-point hits in
    `servoed` servoed insertions (None before the first observation or while every one missed)."""
    if servoed == 0 or hits == 0:
        return None
    rate_lower = float(stats.beta.ppf(1.0 - confidence, hits, servoed - hits + 1))
    if rate_lower >= 1.0:
        return 0.0
    return clearance_mm / math.sqrt(-2.0 * math.log(1.0 - rate_lower))
