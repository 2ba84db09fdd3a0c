"""Scores from per-episode records, per the protocol.

* ``SR(C)`` = successes / episodes at ``C`` (the real count); ``SR`` = the mean of ``SR(C)`` over
  the distance set (the paper track), or, for a pooled track (the search track), successes /
  episodes over all distances, with the same numbers per bin of C in ``per_bin``
  (:func:`score` with ``track``).
* Intervals: ``ci_low`` / ``ci_high`` per ``C`` and ``sr_ci_low`` / ``sr_ci_high`` for ``SR`` come
  from a 95 % percentile cluster bootstrap over areas (:func:`cluster_intervals`). Areas are the
  independent units: the episodes of one area are correlated, and the trials of a stochastic agent
  repeat the same episodes, so neither counts as an independent draw. The pooled Wilson interval,
  which does treat every record of every trial as one, is kept as ``wilson_low`` /
  ``wilson_high`` for reference only; it is too narrow.
* Normalized score, given the blind reference SR per ``C``: ``(SR(C) - blind) / (1 - blind)``,
  undefined (``None``) where the blind reference is 1; the overall value is the normalized mean,
  ``(SR - mean blind) / (1 - mean blind)`` over every C (as D4RL normalizes its aggregate), with
  the SR's interval mapped the same way. The blind values are the caller's: results files use the
  larger of the exact blind reference and the blind optimum on the evaluated episodes
  (``reference.normalized_against``, :func:`agl_bench.score.reference.normalizing_blind`).
* Per ``C`` also: SPL = mean of ``S_i * C_i / max(C_i, steps_i)``, mean steps on success, mean
  final Manhattan distance on failure.
* Trials: SR per trial (overall and per C), and the mean and sample standard deviation
  (ddof 1) over trials.

Pooled numbers (``per_distance``) count every record of every trial. The same function scores a
fresh run and re-scores a submitted results file, so the two can be compared exactly: the bootstrap
draws from a fixed seed and does not depend on the order of the records.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from statistics import NormalDist
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from agl_bench.core.tracks import Track

Z95 = 1.959963984540054
CI_LEVEL = 0.95
BOOTSTRAP_REPLICATES = 2000
BOOTSTRAP_SEED = 0

# ``<split>/<area>/C<distance>/<k>``: the episode ids manifests write.
_EPISODE_ID = re.compile(r"^[^/]+/(.+)/C\d+/\d+$")


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion."""
    if n <= 0:
        return 0.0, 1.0
    return wilson_rate(successes / n, n, z)


def wilson_rate(p: float, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for an observed proportion ``p`` of ``n`` draws (``p * n`` need not
    be a whole number)."""
    if n <= 0:
        return 0.0, 1.0
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if p <= 0 else max(0.0, centre - half)
    hi = 1.0 if p >= 1 else min(1.0, centre + half)
    return lo, hi


def _mean(values: Sequence[float]) -> float | None:
    """The mean, from a correctly rounded sum (so it does not depend on the order)."""
    return math.fsum(values) / len(values) if values else None


def _std(values: Sequence[float]) -> float:
    """Sample standard deviation (ddof 1); 0 for fewer than two values."""
    if len(values) < 2:
        return 0.0
    m = sum(values) / len(values)
    return math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))


def _round(x: float | None, digits: int = 6) -> float | None:
    return None if x is None else round(float(x), digits)


def cluster_of(record: Mapping[str, Any], index: int) -> str:
    """The independent unit (cluster) a record belongs to: its area.

    ``area_id`` when the record has one; for older files without it, the area part of an episode id
    of the form ``<split>/<area>/C<d>/<k>``; else the episode id itself (each distinct episode is
    its own cluster, its trials inside it); a record with neither is a cluster of its own.
    """
    area = record.get("area_id")
    if area is not None:
        return f"area:{area}"
    episode = record.get("episode_id")
    if episode is not None:
        found = _EPISODE_ID.match(str(episode))
        return f"area:{found.group(1)}" if found else f"episode:{episode}"
    return f"record:{index}"


def score_distance(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Pooled metrics of one distance from its records.

    ``wilson_low`` / ``wilson_high`` is the Wilson interval of all records pooled as independent
    draws; :func:`score` adds the cluster-bootstrap interval (``ci_low`` / ``ci_high``).
    """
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
        "wilson_low": _round(lo),
        "wilson_high": _round(hi),
        "spl": _round(_mean(spl) or 0.0),
        "mean_steps_success": _round(_mean([r["steps"] for r in wins])),
        "mean_final_distance_failure": _round(_mean([r["final_distance"] for r in losses])),
    }


def _percentile(values: np.ndarray, level: float) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = np.quantile(finite, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def _spread(values: np.ndarray) -> bool:
    finite = values[np.isfinite(values)]
    return finite.size > 0 and bool(finite.max() > finite.min())


def cluster_intervals(
    successes: np.ndarray,
    counts: np.ndarray,
    blind: Sequence[float | None] | None = None,
    replicates: int = BOOTSTRAP_REPLICATES,
    seed: int = BOOTSTRAP_SEED,
    level: float = CI_LEVEL,
    floor_n: Sequence[int] | None = None,
) -> dict[str, Any]:
    """Percentile cluster-bootstrap intervals from per-cluster totals.

    ``successes`` and ``counts`` are ``(clusters, distances)`` integer arrays: the successes and
    the records of each cluster (area) at each distance, all trials included. A replicate draws as
    many clusters as there are, uniformly with replacement, the SAME draw for every distance, and
    computes ``SR*(C)`` = drawn successes / drawn records at ``C``, their mean over the distances
    (the SR) and, with ``blind``, the mean normalized score over the distances where it is defined.
    The draw is a multinomial count over the distinct cluster profiles (rows of successes and
    counts); that is the same distribution as drawing cluster indices, costs the number of
    distinct profiles rather than clusters, and makes the result independent of the order and
    names of the clusters. The generator is ``numpy.random.default_rng(seed)``, so the same
    records give bit-identical intervals.

    Fallback: where every cluster with records at ``C`` has the same SR (all 0, all 1, ...), every
    replicate equals the estimate and the bootstrap interval has zero width. There the interval is
    the Wilson interval of the estimate with ``n`` = the number of clusters at ``C``, which is
    conservative (it counts clusters, not records). A joint interval (SR, normalized) whose
    replicates have zero spread is the mean of the per-distance intervals. Distances that
    degenerate add no spread to the joint intervals of the others.

    Floor: near SR 0 or 1, with very few clusters that differ (say one failure in one area out of
    50), the percentile bootstrap is too short. With ``floor_n`` (per distance: the number of
    distinct episodes, i.e. independent draws of a pair, trials not counted), each interval is
    widened to contain the Wilson interval of the estimate on that many draws. Repeating trials
    adds no draws, so the floor does not narrow with the number of trials (a floor at the pooled
    Wilson interval would).

    Returns per distance lists ``ci_low``, ``ci_high``, ``areas`` and the joint ``sr_ci`` and
    ``normalized_ci`` (``None`` when no distance has a defined blind reference).
    """
    if replicates < 1:
        raise ValueError(f"replicates must be at least 1, got {replicates}")
    s = np.asarray(successes, dtype=np.int64)
    s = s[:, None] if s.ndim == 1 else s
    n = np.asarray(counts, dtype=np.int64).reshape(s.shape)
    k = s.shape[1]
    keep = n.sum(axis=1) > 0
    s, n = s[keep], n[keep]
    n_clusters = int(s.shape[0])
    areas = [int((n[:, j] > 0).sum()) for j in range(k)]
    total_s, total_n = s.sum(axis=0), n.sum(axis=0)
    estimate = np.where(total_n > 0, total_s / np.maximum(total_n, 1), 0.0)

    if n_clusters:
        profiles, freq = np.unique(np.concatenate([s, n], axis=1), axis=0, return_counts=True)
        rng = np.random.default_rng(seed)
        draws = rng.multinomial(n_clusters, freq / n_clusters, size=replicates)
        rep_s = draws @ profiles[:, :k]
        rep_n = draws @ profiles[:, k:]
    else:
        rep_s = rep_n = np.zeros((replicates, k), dtype=np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        rep = np.where(rep_n > 0, rep_s / rep_n, np.nan)
    # A distance without any records scores 0 (as its point estimate does).
    rep[:, total_n == 0] = 0.0

    z = Z95 if level == CI_LEVEL else NormalDist().inv_cdf((1 + level) / 2)
    ci_low: list[float] = []
    ci_high: list[float] = []
    for j in range(k):
        present = n[:, j] > 0
        sj, nj = s[present, j], n[present, j]
        if not present.any():
            lo, hi = 0.0, 1.0
        elif np.all(sj * nj[0] == sj[0] * nj):  # every cluster has the same SR
            lo, hi = wilson_rate(float(estimate[j]), areas[j], z)
        else:
            lo, hi = _percentile(rep[:, j], level)
        if floor_n is not None and present.any() and floor_n[j] > 0:
            flo, fhi = wilson_rate(float(estimate[j]), int(floor_n[j]), z)
            lo, hi = min(lo, flo), max(hi, fhi)
        ci_low.append(lo)
        ci_high.append(hi)

    def joint(columns: list[int], refs: list[float]) -> tuple[float, float]:
        """Interval of the mean over ``columns`` of ``(SR*(C) - ref) / (1 - ref)``."""
        pairs = list(zip(columns, refs, strict=True))
        lows = [(ci_low[j] - b) / (1.0 - b) for j, b in pairs]
        highs = [(ci_high[j] - b) / (1.0 - b) for j, b in pairs]
        if len(pairs) == 1:  # one distance: its own (floored) interval, mapped
            return lows[0], highs[0]
        values = np.mean([(rep[:, j] - b) / (1.0 - b) for j, b in pairs], axis=0)
        if not _spread(values):
            return sum(lows) / len(lows), sum(highs) / len(highs)
        lo, hi = _percentile(values, level)
        if floor_n is not None:
            # The floor of the mean: independent distances, each with the Wilson-style variance
            # (p (1 - p) + z^2 / 4n) / n of its distinct episodes.
            var = 0.0
            for j, b in pairs:
                m, p = max(int(floor_n[j]), 1), float(estimate[j])
                var += (p * (1 - p) + z * z / (4 * m)) / m / (1.0 - b) ** 2
            centre = float(np.mean([(estimate[j] - b) / (1.0 - b) for j, b in pairs]))
            half = z * math.sqrt(var) / len(pairs)
            lo, hi = min(lo, centre - half), max(hi, centre + half)
        # Stay inside what the score can be: SR in [0, 1] maps to [mean of -b / (1 - b), 1].
        floor = float(np.mean([-b / (1.0 - b) for _, b in pairs]))
        return max(lo, floor), min(hi, 1.0)

    sr_ci = joint(list(range(k)), [0.0] * k) if k else (0.0, 1.0)
    normalized_ci: tuple[float, float] | None = None
    if blind is not None:
        defined = [(j, b) for j, b in enumerate(blind) if b is not None and b < 1.0]
        if defined:
            normalized_ci = joint([j for j, _ in defined], [float(b) for _, b in defined])
    return {
        "ci_low": ci_low,
        "ci_high": ci_high,
        "areas": areas,
        "clusters": n_clusters,
        "sr_ci": sr_ci,
        "normalized_ci": normalized_ci,
    }


def ci_method(replicates: int = BOOTSTRAP_REPLICATES, level: float = CI_LEVEL) -> str:
    """The one-line description of the intervals that results files carry."""
    return (
        f"{level:.0%} percentile cluster bootstrap over areas ({replicates} replicates, "
        f"trials kept inside their area; never narrower than Wilson on the distinct episodes)"
    )


def _normalized(sr: float, blind: float | None) -> float | None:
    if blind is None or blind >= 1.0:
        return None
    return (sr - blind) / (1.0 - blind)


def normalized_mean(
    sr: float, interval: tuple[float, float], blind: float | None
) -> tuple[float | None, tuple[float, float] | None]:
    """The normalized aggregate ``(SR - blind) / (1 - blind)`` and its interval.

    ``blind`` is the aggregate blind value (the mean over every C, or pooled); the map is
    increasing and affine, so the SR's interval maps onto the normalized score's. ``(None, None)``
    where ``blind`` is missing or 1 (no score can rise above a blind agent: undefined).
    """
    norm = _normalized(sr, blind)
    if norm is None or blind is None:
        return None, None
    lo, hi = interval
    return norm, ((lo - blind) / (1.0 - blind), (hi - blind) / (1.0 - blind))


def _group(
    pooled: dict[str, Any], boot: dict[str, Any], j: int, norm: float | None
) -> dict[str, Any]:
    """The metrics of one group of records (a distance or a bin of them): the pooled counts of
    :func:`score_distance`, column ``j`` of the bootstrap, and the normalized score."""
    return {
        "sr": pooled["sr"],
        "n": pooled["n"],
        "successes": pooled["successes"],
        "areas": boot["areas"][j],
        "ci_low": _round(boot["ci_low"][j]),
        "ci_high": _round(boot["ci_high"][j]),
        "wilson_low": pooled["wilson_low"],
        "wilson_high": pooled["wilson_high"],
        "normalized": _round(norm),
        "spl": pooled["spl"],
        "mean_steps_success": pooled["mean_steps_success"],
        "mean_final_distance_failure": pooled["mean_final_distance_failure"],
    }


def score(
    records: Iterable[Mapping[str, Any]],
    distances: Sequence[int],
    blind: Mapping[Any, float] | None = None,
    *,
    replicates: int = BOOTSTRAP_REPLICATES,
    seed: int = BOOTSTRAP_SEED,
    track: Track | None = None,
    blind_pooled: float | None = None,
    blind_bins: Mapping[str, float] | None = None,
    blind_mean: float | None = None,
) -> dict[str, Any]:
    """All metrics of a run: pooled per distance, overall, and per trial.

    ``blind`` maps a distance (an int or its string) to the blind reference SR at that distance;
    with it, ``normalized`` is filled in per distance and overall. The overall one is the
    normalized mean ``(SR - blind_mean) / (1 - blind_mean)``; ``blind_mean`` defaults to the mean
    of ``blind`` over every distance (None when one lacks a value). The intervals are those of
    :func:`cluster_intervals`; the defaults of ``replicates`` and ``seed`` are the ones results
    files and the leaderboard use.

    ``track`` (default: the paper track) sets the aggregation. For a pooled track (the search
    track) ``sr`` is successes / records over all the distances, with its area-bootstrap interval
    (areas resampled, pooled successes over pooled records), ``spl`` the mean over records, each
    trial's SR pooled too, and ``per_bin`` the pooled numbers of each bin of C
    (:meth:`~agl_bench.core.tracks.Track.bin_labels`); ``normalized`` is then
    ``(SR - blind_pooled) / (1 - blind_pooled)`` and, per bin, against ``blind_bins``.
    """
    records = list(records)
    metrics = _score_mean_over_c(records, distances, blind, replicates, seed, blind_mean)
    if track is None or not track.pooled:
        return metrics
    return _score_pooled(
        metrics, records, distances, track, blind_pooled, blind_bins, replicates, seed
    )


def _score_mean_over_c(
    records: list[Mapping[str, Any]],
    distances: Sequence[int],
    blind: Mapping[Any, float] | None,
    replicates: int,
    seed: int,
    blind_mean: float | None = None,
) -> dict[str, Any]:
    """The paper track's metrics (SR = the mean of SR(C)); also the per-C part of every track."""
    by_distance: dict[int, list[Mapping[str, Any]]] = defaultdict(list)
    by_trial: dict[int, dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    column = {int(d): j for j, d in enumerate(distances)}
    clusters: dict[str, list[int]] = {}
    k = len(distances)
    for i, r in enumerate(records):
        d = int(r["distance"])
        by_distance[d].append(r)
        by_trial[int(r["trial"])][d].append(bool(r["success"]))
        j = column.get(d)
        if j is not None:
            totals = clusters.setdefault(cluster_of(r, i), [0] * (2 * k))
            totals[j] += 1 if r["success"] else 0
            totals[k + j] += 1
    table = np.array(list(clusters.values()), dtype=np.int64).reshape(len(clusters), 2 * k)
    refs: list[float | None] | None = None
    if blind is not None:
        given = {int(c): float(v) for c, v in blind.items() if v is not None}
        refs = [given.get(int(d)) for d in distances]
    distinct = [
        len({r.get("episode_id", id(r)) for r in by_distance.get(int(d), [])}) for d in distances
    ]
    boot = cluster_intervals(
        table[:, :k], table[:, k:], replicates=replicates, seed=seed, floor_n=distinct
    )

    per_distance: dict[str, dict[str, Any]] = {}
    raw: list[float] = []
    for j, d in enumerate(distances):
        pooled = score_distance(by_distance.get(d, []))
        raw_sr = pooled["successes"] / pooled["n"] if pooled["n"] else 0.0
        raw.append(raw_sr)
        norm = _normalized(raw_sr, refs[j]) if refs is not None else None
        per_distance[str(d)] = _group(pooled, boot, j, norm)
    sr = _mean([per_distance[str(d)]["sr"] for d in distances]) or 0.0
    if blind_mean is None and refs is not None and refs and all(b is not None for b in refs):
        blind_mean = math.fsum(float(b) for b in refs if b is not None) / len(refs)
    mean_norm, norm_ci = normalized_mean(_mean(raw) or 0.0, boot["sr_ci"], blind_mean)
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
        "sr_ci_low": _round(boot["sr_ci"][0]),
        "sr_ci_high": _round(boot["sr_ci"][1]),
        "normalized": _round(mean_norm),
        "normalized_ci_low": _round(norm_ci[0]) if norm_ci else None,
        "normalized_ci_high": _round(norm_ci[1]) if norm_ci else None,
        "ci_method": ci_method(replicates),
        "spl": _round(_mean([per_distance[str(d)]["spl"] for d in distances]) or 0.0),
        "n": sum(per_distance[str(d)]["n"] for d in distances),
        "trials": trials,
        "trial_sr_mean": _round(mean),
        "trial_sr_std": _round(std),
        "trial_per_distance": per_c_std,
    }


def _score_pooled(
    metrics: dict[str, Any],
    records: list[Mapping[str, Any]],
    distances: Sequence[int],
    track: Track,
    blind_pooled: float | None,
    blind_bins: Mapping[str, float] | None,
    replicates: int,
    seed: int,
) -> dict[str, Any]:
    """Replace the overall numbers of ``metrics`` by the pooled ones and add ``per_bin``."""
    wanted = {int(d) for d in distances}
    bins = track.bin_labels(sorted(wanted))
    labels = list(bins)
    column = {int(c): j for j, cs in enumerate(bins.values()) for c in cs}
    kept = [(i, r) for i, r in enumerate(records) if int(r["distance"]) in wanted]
    k = len(labels)
    clusters: dict[str, list[int]] = {}
    by_bin: dict[int, list[Mapping[str, Any]]] = defaultdict(list)
    by_trial: dict[int, list[bool]] = defaultdict(list)
    by_trial_bin: dict[int, dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    for i, r in kept:
        j = column[int(r["distance"])]
        by_bin[j].append(r)
        by_trial[int(r["trial"])].append(bool(r["success"]))
        by_trial_bin[int(r["trial"])][j].append(bool(r["success"]))
        totals = clusters.setdefault(cluster_of(r, i), [0] * (2 * k))
        totals[j] += 1 if r["success"] else 0
        totals[k + j] += 1
    table = np.array(list(clusters.values()), dtype=np.int64).reshape(len(clusters), 2 * k)
    refs = None
    if blind_bins is not None:
        refs = [None if blind_bins.get(b) is None else float(blind_bins[b]) for b in labels]
    distinct = [len({r.get("episode_id", id(r)) for r in by_bin.get(j, [])}) for j in range(k)]
    boot = cluster_intervals(
        table[:, :k], table[:, k:], replicates=replicates, seed=seed, floor_n=distinct
    )
    per_bin: dict[str, dict[str, Any]] = {}
    for j, label in enumerate(labels):
        pooled = score_distance(by_bin.get(j, []))
        raw = pooled["successes"] / pooled["n"] if pooled["n"] else 0.0
        norm = _normalized(raw, refs[j]) if refs is not None else None
        per_bin[label] = {"distances": list(bins[label]), **_group(pooled, boot, j, norm)}
    # The pooled SR: one column of per-area totals, resampled the same way.
    whole = cluster_intervals(
        table[:, :k].sum(axis=1),
        table[:, k:].sum(axis=1),
        replicates=replicates,
        seed=seed,
        floor_n=[len({r.get("episode_id", id(r)) for _, r in kept})],
    )
    everything = score_distance([r for _, r in kept])
    raw_sr = everything["successes"] / everything["n"] if everything["n"] else 0.0
    norm, norm_ci = normalized_mean(raw_sr, (whole["ci_low"][0], whole["ci_high"][0]), blind_pooled)
    trials: list[dict[str, Any]] = []
    trial_srs: list[float] = []
    for old in metrics["trials"]:
        t = int(old["trial"])
        outcomes = by_trial.get(t, [])
        value = sum(outcomes) / len(outcomes) if outcomes else 0.0
        trial_srs.append(value)
        per_b = {
            label: round(sum(v) / len(v), 6)
            for j, label in enumerate(labels)
            if (v := by_trial_bin[t].get(j, []))
        }
        trials.append({**old, "sr": round(value, 6), "per_bin": per_b})
    return {
        **metrics,
        "aggregation": track.aggregation,
        "sr": everything["sr"],
        "sr_ci_low": _round(whole["ci_low"][0]),
        "sr_ci_high": _round(whole["ci_high"][0]),
        "wilson_low": everything["wilson_low"],
        "wilson_high": everything["wilson_high"],
        "areas": whole["clusters"],
        "normalized": _round(norm),
        "normalized_ci_low": _round(norm_ci[0]) if norm_ci else None,
        "normalized_ci_high": _round(norm_ci[1]) if norm_ci else None,
        "spl": everything["spl"],
        "n": everything["n"],
        "successes": everything["successes"],
        "per_bin": per_bin,
        "trials": trials,
        "trial_sr_mean": _round(_mean(trial_srs) or 0.0),
        "trial_sr_std": _round(_std(trial_srs)),
    }
