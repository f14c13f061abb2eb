"""Parameter sweeps of the blind-spot evaluation (issue 11, item 3), one parameter at a time from the defaults.

- P (Eq. 12) and r_m (Eq. 13): the paper's proxy F1 (Eq. 15); against the truth, the set that parameter moves
  (G for P, M for r_m): the detector itself does not depend on them.
- The density threshold of the mesh stage's Eq. 6 (`mesh.density_threshold`, 0.3 x mean; the mesh's `density`
  vertex property read as `mesh.density_reading`, limrsf.mesh.blindspots.density_rule): the detector's blind
  vertices are that rule alone, scored against the proxy and against the truth. Over the thresholds this is the
  detector's precision-recall curve.

Eq. 11's densities are computed once and reused by every point of the sweeps. The Poisson depth (each value a new
mesh) is swept by limrsf.eval.depth_sweep. A setting is chosen on some seeds and reported on others with
`mean_scores` / `choose_setting` (bench/bench_eval_sweeps.py: tuning seeds 0-2, held-out 100-102).
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from limrsf.config import Config
from limrsf.errors import EvalError
from limrsf.eval.blindspot_metrics import BlindSpotMetrics, evaluate_blindspots, point_density
from limrsf.eval.blindspot_truth import BlindSpotScore, BlindSpotTruth, score_flag_sets
from limrsf.mesh.types import Mesh

PERCENTILES = (30.0, 40.0, 50.0, 60.0, 70.0, 80.0)
MAPPING_RADII_M = (0.1, 0.25, 0.5, 0.75, 1.0)
DENSITY_THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)


@dataclass(frozen=True)
class SweepPoint:
    """One setting: the parameter moved, its value, the proxy metrics (Eq. 11-15) and, with a truth, the score
    of the set that parameter moves (see the module docstring)."""

    parameter: str  # "percentile", "mapping_radius", "density_threshold" (or "poisson_depth", depth_sweep)
    value: float
    proxy: BlindSpotMetrics
    truth: BlindSpotScore | None

    def as_dict(self) -> dict[str, Any]:
        return {"parameter": self.parameter, "value": self.value, "proxy": self.proxy.as_dict(),
                "truth": None if self.truth is None else self.truth.as_dict()}


def sweep_blindspots(points: np.ndarray, mesh: Mesh, cfg: Config | None = None, truth: BlindSpotTruth | None = None,
                     percentiles=PERCENTILES, mapping_radii=MAPPING_RADII_M,
                     density_thresholds=DENSITY_THRESHOLDS, density: np.ndarray | None = None) -> list[SweepPoint]:
    """The three sweeps of the module docstring for a cloud (N, 3) and a mesh with `blind` (and `density` for the
    threshold sweep), map frame, metres; `truth` scores each point against a synthetic session too. `density`:
    Eq. 11 of the cloud at `eval.density_radius_m`, when already computed."""
    cfg = cfg or Config()
    e, mc = cfg.eval, cfg.mesh
    if "blind" not in mesh.properties:
        raise EvalError("the mesh has no 'blind' vertex property to sweep from")
    rho = point_density(points, e.density_radius_m) if density is None else np.asarray(density)
    blind = np.asarray(mesh.properties["blind"], bool)

    def proxy(b: np.ndarray, p: float, rm: float):
        return evaluate_blindspots(points, mesh.vertices, b, e.density_radius_m, p, rm, density=rho)

    # (parameter, value, proxy metrics, the set scored against the truth, on the cloud or the mesh's vertices)
    rows: list[tuple[str, float, BlindSpotMetrics, np.ndarray, bool]] = []
    for p in percentiles:
        m, sets = proxy(blind, p, e.mapping_radius_m)
        rows.append(("percentile", float(p), m, sets.low, True))
    for rm in mapping_radii:
        m, sets = proxy(blind, e.percentile, rm)
        rows.append(("mapping_radius", float(rm), m, sets.mapped, True))
    if density_thresholds and "density" in mesh.properties:
        from limrsf.mesh.blindspots import density_rule

        for t in density_thresholds:
            b = density_rule(mesh.properties["density"], t, mc.density_reading)
            m, _ = proxy(b, e.percentile, e.mapping_radius_m)
            rows.append(("density_threshold", float(t), m, b, False))
    scores: list = [None] * len(rows)
    if truth is not None:  # the point-to-element pairs found once per point set, for all its flag sets
        for on_cloud, pts in ((True, points), (False, mesh.vertices)):
            idx = [i for i, r in enumerate(rows) if r[4] == on_cloud]
            if idx:
                for i, sc in zip(idx, score_flag_sets(pts, [rows[i][3] for i in idx], truth)):
                    scores[i] = sc
    out = [SweepPoint(name, value, m, sc) for (name, value, m, _, _), sc in zip(rows, scores)]
    return out


def best(points: list[SweepPoint], parameter: str, against: str = "truth") -> SweepPoint:
    """The sweep point of `parameter` with the highest F1 against "truth" or "proxy" (first of ties)."""
    pts = [s for s in points if s.parameter == parameter and (against == "proxy" or s.truth is not None)]
    if not pts:
        raise EvalError(f"no sweep of {parameter} scored against the {against}")
    f1 = [s.proxy.f1 if against == "proxy" else s.truth.f1 for s in pts]
    return pts[int(np.argmax(f1))]


def mean_scores(per_seed: Sequence[Mapping[Hashable, SweepPoint]], against: str = "truth"
                ) -> dict[Hashable, tuple[float, float, float]]:
    """Per setting (a key present in every seed's mapping), the mean (precision, recall, F1) over the seeds
    against "truth" or "proxy"; settings in the first seed's order."""
    if against not in ("truth", "proxy"):
        raise EvalError(f"against must be 'truth' or 'proxy', not {against!r}")
    keys = [k for k in per_seed[0] if all(k in s for s in per_seed)] if per_seed else []
    out = {}
    for k in keys:
        pts = [s[k] for s in per_seed]
        if against == "truth" and any(p.truth is None for p in pts):
            raise EvalError(f"setting {k} has no truth score on every seed")
        sc = [p.proxy if against == "proxy" else p.truth for p in pts]
        out[k] = (float(np.mean([x.precision for x in sc])), float(np.mean([x.recall for x in sc])),
                  float(np.mean([x.f1 for x in sc])))
    return out


def choose_setting(per_seed: Sequence[Mapping[Hashable, SweepPoint]], against: str = "truth") -> Hashable:
    """The setting with the highest mean F1 over the seeds (first of ties): chosen on tuning seeds, it is then
    reported on held-out ones."""
    means = mean_scores(per_seed, against)
    if not means:
        raise EvalError("no setting was scored on every seed")
    keys = list(means)
    return keys[int(np.argmax([means[k][2] for k in keys]))]
