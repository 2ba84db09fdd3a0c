"""Scores: SR per C with real denominators, cluster-bootstrap and Wilson intervals, normalized
scores, SPL, trials."""

from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest

from agl_bench.score.scoring import cluster_intervals, score, wilson, wilson_rate


def rec(distance: int, success: bool, steps: int, trial: int = 0, final: int = 0) -> dict:
    return {
        "distance": distance,
        "success": success,
        "steps": steps,
        "trial": trial,
        "final_distance": 0 if success else final,
    }


def test_wilson_known_values() -> None:
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson(0, 25)
    assert lo == 0.0 and hi == pytest.approx(0.1332, abs=1e-4)
    assert wilson(25, 25)[1] == 1.0
    assert wilson(0, 0) == (0.0, 1.0)


def test_sr_uses_the_real_count_and_means_over_distances() -> None:
    records = [rec(4, True, 4), rec(4, False, 10, final=2), rec(4, False, 10, final=4)]
    records += [rec(5, True, 9)]
    m = score(records, (4, 5))
    assert m["per_distance"]["4"]["n"] == 3
    assert m["per_distance"]["4"]["sr"] == pytest.approx(1 / 3, abs=1e-6)
    assert m["per_distance"]["5"]["sr"] == 1.0
    assert m["sr"] == pytest.approx((1 / 3 + 1) / 2, abs=1e-6)
    assert m["per_distance"]["4"]["mean_final_distance_failure"] == 3.0
    assert m["per_distance"]["4"]["mean_steps_success"] == 4.0


def test_spl() -> None:
    m = score([rec(4, True, 4), rec(4, True, 8), rec(4, False, 10)], (4,))
    assert m["per_distance"]["4"]["spl"] == pytest.approx((1 + 0.5 + 0) / 3, abs=1e-6)


def test_trials_mean_and_std() -> None:
    records = [rec(4, True, 4, trial=0), rec(4, False, 10, trial=1)]
    m = score(records, (4,))
    assert [t["sr"] for t in m["trials"]] == [1.0, 0.0]
    assert m["trial_sr_mean"] == 0.5
    assert m["trial_sr_std"] == pytest.approx(0.7071068, abs=1e-6)  # sample std (ddof 1)


def test_a_distance_without_records_scores_zero_with_n_zero() -> None:
    m = score([rec(4, True, 4)], (4, 5))
    assert m["per_distance"]["5"]["n"] == 0 and m["per_distance"]["5"]["sr"] == 0.0


# -- intervals: cluster bootstrap over areas -------------------------------------------------
DISTANCES = (4, 5, 6)


def arec(area: str, distance: int, k: int, success: bool, trial: int = 0) -> dict:
    r = rec(distance, success, distance if success else 10, trial=trial, final=2)
    r["area_id"] = area
    r["episode_id"] = f"test/{area}/C{distance}/{k}"
    return r


def clustered(
    n_areas: int, trials: int = 3, k: int = 5, distances: tuple[int, ...] = DISTANCES
) -> list[dict]:
    """Areas with their own success rate; trials of one episode share an episode rate."""
    rng = np.random.default_rng(0)
    out = []
    for a in range(n_areas):
        p = rng.beta(2, 3)
        for d in distances:
            for i in range(k):
                q = rng.beta(4 * p + 1e-9, 4 * (1 - p) + 1e-9)
                out += [arec(f"a{a:03d}", d, i, bool(rng.random() < q), t) for t in range(trials)]
    return out


def width(m: dict, c: int, low: str = "ci_low", high: str = "ci_high") -> float:
    d = m["per_distance"][str(c)]
    return d[high] - d[low]


def test_intervals_are_deterministic_and_ignore_record_order() -> None:
    records = clustered(20)
    first = score(records, DISTANCES)
    assert score(records, DISTANCES) == first
    shuffled = list(records)
    random.Random(3).shuffle(shuffled)
    assert score(shuffled, DISTANCES) == first
    renamed = [{**r, "area_id": "z" + r["area_id"]} for r in records]  # names do not matter
    assert score(renamed, DISTANCES)["per_distance"] == first["per_distance"]
    d = first["per_distance"]["4"]
    assert d["areas"] == 20 and d["n"] == 20 * 5 * 3
    assert d["ci_low"] < d["sr"] < d["ci_high"]
    assert first["sr_ci_low"] < first["sr"] < first["sr_ci_high"]
    assert "cluster bootstrap over areas" in first["ci_method"]
    assert "2000 replicates" in first["ci_method"]


def test_correlated_areas_give_a_much_wider_interval_than_pooled_wilson() -> None:
    # Every area all-success or all-failure at every C, 5 trials: 1,000 records per C but only
    # 40 independent units.
    records = [
        arec(f"a{a}", d, i, a % 2 == 0, t)
        for a in range(40)
        for d in DISTANCES
        for i in range(5)
        for t in range(5)
    ]
    m = score(records, DISTANCES)
    for c in DISTANCES:
        assert m["per_distance"][str(c)]["sr"] == 0.5
        assert width(m, c) >= 3 * width(m, c, "wilson_low", "wilson_high")
        assert width(m, c) == pytest.approx(2 * 1.96 * 0.5 / math.sqrt(40), rel=0.2)
    # The mean-SR interval resamples areas jointly across C: an area that fails at one C fails at
    # all, so the mean is as uncertain as one C (independent draws per C would shrink it by
    # about sqrt(3)).
    sr_width = m["sr_ci_high"] - m["sr_ci_low"]
    assert sr_width >= 0.85 * width(m, 4)


def test_independent_records_give_about_the_wilson_interval() -> None:
    rng = np.random.default_rng(1)
    records = [arec(f"a{a}", 4, 0, bool(rng.random() < 0.3)) for a in range(400)]
    m = score(records, (4,))
    cluster, pooled = width(m, 4), width(m, 4, "wilson_low", "wilson_high")
    assert cluster == pytest.approx(pooled, rel=0.25)
    assert m["per_distance"]["4"]["areas"] == 400


def test_repeating_trials_does_not_narrow_the_interval() -> None:
    one = clustered(15, trials=1)
    five = [{**r, "trial": t} for r in one for t in range(5)]
    m1, m5 = score(one, DISTANCES), score(five, DISTANCES)
    for c in map(str, DISTANCES):
        a, b = m1["per_distance"][c], m5["per_distance"][c]
        assert (a["ci_low"], a["ci_high"], a["sr"]) == (b["ci_low"], b["ci_high"], b["sr"])
        assert b["n"] == 5 * a["n"]
        assert b["wilson_high"] - b["wilson_low"] < 0.6 * (a["wilson_high"] - a["wilson_low"])
    assert (m1["sr_ci_low"], m1["sr_ci_high"]) == (m5["sr_ci_low"], m5["sr_ci_high"])


def test_degenerate_bootstrap_falls_back_to_wilson_on_the_number_of_areas() -> None:
    wins = [arec(f"a{a}", 4, i, True, t) for a in range(30) for i in range(5) for t in range(5)]
    d = score(wins, (4,))["per_distance"]["4"]
    lo, hi = wilson(30, 30)
    assert (d["ci_low"], d["ci_high"]) == (pytest.approx(lo, abs=1e-6), 1.0)
    assert d["wilson_low"] > d["ci_low"]  # the pooled one counts 750 records
    losses = [{**r, "success": False} for r in wins]
    d = score(losses, (4,))["per_distance"]["4"]
    assert (d["ci_low"], d["ci_high"]) == (0.0, pytest.approx(wilson(0, 30)[1], abs=1e-6))
    # Every area at 2 of 5: the same rate everywhere, Wilson at 0.4 with n = 30 areas.
    same = [arec(f"a{a}", 4, i, i < 2) for a in range(30) for i in range(5)]
    m = score(same, (4,))
    lo, hi = wilson_rate(0.4, 30)
    assert m["per_distance"]["4"]["ci_low"] == pytest.approx(lo, abs=1e-6)
    assert m["per_distance"]["4"]["ci_high"] == pytest.approx(hi, abs=1e-6)
    assert (m["sr_ci_low"], m["sr_ci_high"]) == (pytest.approx(lo, abs=1e-6), pytest.approx(hi))


def test_records_without_area_id_use_the_episode_id() -> None:
    records = clustered(12)
    old = [{k: v for k, v in r.items() if k != "area_id"} for r in records]
    assert score(old, DISTANCES) == score(records, DISTANCES)
    # Episode ids without an area part: each episode is a cluster, its trials inside it.
    odd = [{**r, "episode_id": r["episode_id"].replace("/", "-")} for r in old]
    assert score(odd, DISTANCES)["per_distance"]["4"]["areas"] == 12 * 5
    # Neither id: each record is its own cluster.
    assert score(records_without_ids(records), DISTANCES)["per_distance"]["4"]["areas"] == 12 * 15


def records_without_ids(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in ("area_id", "episode_id")} for r in records]


def test_normalized_score() -> None:
    records = [arec(f"a{a}", 4, 0, a % 4 != 0) for a in range(40)]  # SR(4) = 0.75
    records += [arec(f"a{a}", 5, 0, True) for a in range(40)]
    m = score(records, (4, 5), blind={4: 0.5, 5: 1.0})
    assert m["per_distance"]["4"]["normalized"] == pytest.approx(0.5)
    assert m["per_distance"]["5"]["normalized"] is None  # blind = 1: undefined
    # The normalized mean over every C: (0.875 - 0.75) / (1 - 0.75), C = 5 (blind 1) included.
    assert m["normalized"] == pytest.approx(0.5)
    # Its interval is the mean SR's, mapped by (x - 0.75) / 0.25.
    assert m["normalized_ci_low"] == pytest.approx((m["sr_ci_low"] - 0.75) / 0.25, abs=1e-5)
    assert m["normalized_ci_high"] == pytest.approx((m["sr_ci_high"] - 0.75) / 0.25, abs=1e-5)
    assert score(records, (4, 5), blind={"4": 0.5, "5": 1.0}) == m  # results files: str keys
    plain = score(records, (4, 5))
    assert plain["normalized"] is None and plain["normalized_ci_low"] is None
    assert plain["per_distance"]["4"]["normalized"] is None
    both = score(records, (4, 5), blind={4: 0.5, 5: 0.8})
    assert both["per_distance"]["5"]["normalized"] == pytest.approx(1.0)
    # (0.875 - 0.65) / 0.35, not the mean of the per-C values (0.75).
    assert both["normalized"] == pytest.approx(0.225 / 0.35)
    assert score(records, (4, 5), blind={4: 0.5, 5: 0.8}, blind_mean=0.7)["normalized"] == (
        pytest.approx(0.175 / 0.3)
    )
    assert score(records, (4, 5), blind={4: 1.0, 5: 1.0})["normalized"] is None


def test_cluster_interval_covers_the_truth_about_95_percent_of_the_time() -> None:
    """200 data sets from a clustered model (area rate ~ Beta(2, 3), episode rate around it,
    3 trials per episode; true SR 0.4): the interval covers 0.4 in 88-99 % of them, where the
    pooled Wilson interval covers it far less often."""
    rng = np.random.default_rng(0)
    n_areas, k, trials, sims = 30, 5, 3, 200
    covered = covered_pooled = 0
    for _ in range(sims):
        p = rng.beta(2, 3, size=n_areas)
        q = rng.beta(4 * p[:, None], 4 * (1 - p[:, None]), size=(n_areas, k))
        wins = rng.binomial(trials, q).sum(axis=1)
        boot = cluster_intervals(wins[:, None], np.full((n_areas, 1), k * trials))
        covered += boot["ci_low"][0] <= 0.4 <= boot["ci_high"][0]
        lo, hi = wilson(int(wins.sum()), n_areas * k * trials)
        covered_pooled += lo <= 0.4 <= hi
    assert 0.88 <= covered / sims <= 0.99
    assert covered_pooled / sims < 0.8


def test_scoring_is_fast() -> None:
    distances = (4, 5, 6, 7, 8)
    records = clustered(50, trials=5, k=5, distances=distances)  # 6,250 records
    assert len(records) == 6250
    start = time.perf_counter()
    score(records, distances)
    assert time.perf_counter() - start < 0.5  # about 0.02 s; loose for busy machines


def test_near_one_the_interval_is_never_narrower_than_wilson_on_distinct_episodes() -> None:
    """One failure in one area out of 50 (5 episodes each, 5 trials): the bootstrap alone is too
    short there; the floor widens it to Wilson on the 250 distinct episodes, whatever the trials."""
    records = [
        arec(f"a{a:02d}", 8, k, not (a == 0 and k == 0 and t == 0), trial=t)
        for a in range(50)
        for k in range(5)
        for t in range(5)
    ]
    d = score(records, [8])["per_distance"]["8"]
    lo, hi = wilson_rate(d["sr"], 250)
    assert d["ci_low"] <= lo + 1e-6 and d["ci_high"] >= hi - 1e-6
    boot_only = cluster_intervals(np.array([[24]] + [[25]] * 49), np.full((50, 1), 25))
    assert d["ci_low"] < boot_only["ci_low"][0]  # the floor widened what the bootstrap gave
