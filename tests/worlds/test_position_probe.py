"""World v2 carries no absolute-position cue; world v1 does, so the probe has the power to tell.

The probe (``agl_bench.worlds.probe``) fits scikit-learn's logistic regression on colour
statistics of train cells to predict each cell's index, then scores test cells. Measured with
these seeds and sizes: world v1 (5 x 5) top-1 0.087 = 2.18x chance; world v2 (8 x 8) top-1
0.0169 = 1.08x chance, and its mean Manhattan error (5.34) is worse than the best constant guess
(4.00). The thresholds are the search track's requirement (at most 1.25x chance, no better than
the constant guess) and, for the control, 1.6x chance (0.58 under the measured 2.18x).
"""

from __future__ import annotations

import numpy as np
import pytest

from agl_bench.worlds.probe import colour_features, probe_positions
from agl_bench.worlds.synthetic import generate_area

pytest.importorskip("sklearn")

PX = 16


def _cells(world: str, grid: int, seeds: range) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for seed in seeds:
        image = generate_area(seed, grid=grid, cell_px=PX, world=world).image
        cells = image.reshape(grid, PX, grid, PX, 3).transpose(0, 2, 1, 3, 4)
        xs.append(colour_features(cells.reshape(-1, PX, PX, 3)))
        ys.append(np.arange(grid * grid))
    return np.concatenate(xs), np.concatenate(ys)


def _probe(world: str, grid: int) -> dict[str, float]:
    train_x, train_y = _cells(world, grid, range(0, 100))
    test_x, test_y = _cells(world, grid, range(10_000, 10_060))  # other seeds: other areas
    return probe_positions(train_x, train_y, test_x, test_y, grid, grid).to_json()


@pytest.mark.slow
def test_world_v2_hides_the_absolute_position() -> None:
    r = _probe("v2", 8)
    assert r["ratio"] <= 1.25, r
    assert r["manhattan"] >= r["constant_manhattan"], r


@pytest.mark.slow
def test_world_v1_shows_it_so_the_probe_can_fail() -> None:
    r = _probe("v1", 5)
    assert r["ratio"] >= 1.6, r
