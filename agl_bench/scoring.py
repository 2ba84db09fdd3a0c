"""Scores from per-episode records, per the protocol.

* ``SR(C)`` = successes / episodes at ``C`` (the real count), with a Wilson 95 % interval;
  ``SR`` = the mean of ``SR(C)`` over the distance set.
* Per ``C`` also: SPL = mean of ``S_i * C_i / max(C_i, steps_i)``, mean steps on success, mean
  final Manhattan distance on failure.
* Trials: SR per trial (overall and per C), and the mean and sample standard deviation
  (ddof 1) over trials.

Pooled numbers (``per_distance``) count every record of every trial. The same function scores a
fresh run and re-scores a submitted results file, so the two can be compared exactly.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

Z95 = 1.959963984540054


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def _mean(values: Sequence[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _std(values: Sequence[float]) -> float:
    """Sample standard deviation (ddof 1); 0 for fewer than two values."""
    if len(values) < 2:
        return 0.0
    m = sum(values) / len(values)
    return math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))


def _round(x: float | None, digits: int = 6) -> float | None:
    return None if x is None else round(float(x), digits)


def score_distance(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Metrics of one distance from its records."""
    n = len(records)
    wins = [r for r in records if r["success"]]
    losses = [r for r in records if not r["success"]]
    lo, hi = wilson(len(wins), n)
    spl = [
        (1.0 if r["success"] else 0.0) * r["distance"] / max(r["distance"], r["steps"])
        for r in records
    ]
    return {
        "sr": _round(len(wins) / n if n else 0.0),
        "n": n,
        "successes": len(wins),
        "ci_low": _round(lo),
        "ci_high": _round(hi),
        "spl": _round(_mean(spl) or 0.0),
        "mean_steps_success": _round(_mean([r["steps"] for r in wins])),
        "mean_final_distance_failure": _round(_mean([r["final_distance"] for r in losses])),
    }


def score(records: Iterable[dict[str, Any]], distances: Sequence[int]) -> dict[str, Any]:
    """All metrics of a run: pooled per distance, overall, and per trial."""
    by_distance: dict[int, list[dict[str, Any]]] = defaultdict(list)
    by_trial: dict[int, dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        by_distance[int(r["distance"])].append(r)
        by_trial[int(r["trial"])][int(r["distance"])].append(bool(r["success"]))
    per_distance = {str(d): score_distance(by_distance.get(d, [])) for d in distances}
    sr = _mean([per_distance[str(d)]["sr"] for d in distances]) or 0.0
    trials: list[dict[str, Any]] = []
    trial_srs: list[float] = []
    per_c_values: dict[int, list[float]] = {d: [] for d in distances}
    for t in sorted(by_trial):
        per_c: dict[str, float] = {}
        for d in distances:
            outcomes = by_trial[t].get(d, [])
            value = sum(outcomes) / len(outcomes) if outcomes else 0.0
            per_c[str(d)] = round(value, 6)
            per_c_values[d].append(value)
        trial_sr = sum(per_c.values()) / len(per_c) if per_c else 0.0
        trial_srs.append(trial_sr)
        trials.append({"trial": t, "sr": round(trial_sr, 6), "per_distance": per_c})
    mean = _mean(trial_srs) or 0.0
    std = _std(trial_srs)
    per_c_std = {
        str(d): {"mean": _round(_mean(v) or 0.0), "std": _round(_std(v))}
        for d, v in per_c_values.items()
    }
    return {
        "per_distance": per_distance,
        "sr": _round(sr),
        "spl": _round(_mean([per_distance[str(d)]["spl"] for d in distances]) or 0.0),
        "n": sum(per_distance[str(d)]["n"] for d in distances),
        "trials": trials,
        "trial_sr_mean": _round(mean),
        "trial_sr_std": _round(std),
        "trial_per_distance": per_c_std,
    }
