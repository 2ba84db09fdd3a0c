"""Scores: Wilson intervals, SR per C with real denominators, SPL, trials."""

from __future__ import annotations

import pytest

from agl_bench.scoring import score, wilson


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
