"""A position probe: can a cell's content alone tell where in its area the cell lies?

A search benchmark needs content whose cues are *relative* to the agent (roads lead to the town,
density rises toward it) and not *absolute* (a coast patch that says "you are on the north
edge"). The probe trains a simple classifier, scikit-learn's multinomial logistic regression, to
predict a cell's index from its features on the train split, and measures on the test split:

* top-1 accuracy against chance ``1 / n_cells``;
* the mean Manhattan error of the predicted cell against the best constant guess (the one cell
  that minimises the mean error on the train cells).

World v1 fails it (its areas are laid out in their own frame: the town near the middle, the
coast along an edge); world v2, cut as windows of a larger continuous world, is built to pass it.
Features are either colour statistics of the pixels (:func:`colour_features`) or the cached
vectors of an encoder. ``python scripts/position_probe.py`` runs it on a manifest.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ProbeResult:
    """What the probe measured (all on the test cells)."""

    n_train: int
    n_test: int
    n_cells: int
    top1: float
    chance: float
    ratio: float
    manhattan: float
    constant_manhattan: float
    constant_cell: int

    def to_json(self) -> dict[str, Any]:
        return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def colour_features(patches: np.ndarray) -> np.ndarray:
    """``(n, 18)`` colour statistics of ``(n, h, w, 3)`` uint8 patches: per channel the mean and
    standard deviation over the patch, and the mean of each quadrant (so the features also see
    *where* in the patch a colour is, e.g. sea to the north of a shore)."""
    x = np.asarray(patches, dtype=np.float32) / 255.0
    h, w = x.shape[1:3]
    parts = [x.mean(axis=(1, 2)), x.std(axis=(1, 2))]
    for rows in (slice(0, h // 2), slice(h // 2, h)):
        for cols in (slice(0, w // 2), slice(w // 2, w)):
            parts.append(x[:, rows, cols].mean(axis=(1, 2)))
    return np.concatenate(parts, axis=1)


def probe_positions(
    train_x: np.ndarray,
    train_cell: np.ndarray,
    test_x: np.ndarray,
    test_cell: np.ndarray,
    rows: int,
    cols: int,
    c: float = 1.0,
    max_iter: int = 300,
) -> ProbeResult:
    """Fit the probe on ``(train_x, train_cell)`` and score it on the test cells.

    Args:
        train_x, test_x: ``(n, d)`` features.
        train_cell, test_cell: ``(n,)`` cell indices ``row * cols + col``.
        rows, cols: The grid.
        c: Inverse L2 strength of the logistic regression.
        max_iter: Solver iterations.
    """
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    n_cells = rows * cols
    model = make_pipeline(StandardScaler(), LogisticRegression(C=c, max_iter=max_iter))
    model.fit(np.asarray(train_x, dtype=np.float64), np.asarray(train_cell))
    pred = model.predict(np.asarray(test_x, dtype=np.float64))
    test_cell = np.asarray(test_cell)

    def manhattan(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.abs(a // cols - b // cols) + np.abs(a % cols - b % cols)

    cells = np.arange(n_cells)
    train_cell = np.asarray(train_cell)
    errors = [float(manhattan(np.full(len(train_cell), k), train_cell).mean()) for k in cells]
    best = int(np.argmin(errors))
    top1 = float((pred == test_cell).mean())
    chance = 1.0 / n_cells
    return ProbeResult(
        n_train=len(train_cell),
        n_test=len(test_cell),
        n_cells=n_cells,
        top1=top1,
        chance=chance,
        ratio=top1 / chance,
        manhattan=float(manhattan(pred, test_cell).mean()),
        constant_manhattan=float(manhattan(np.full(len(test_cell), best), test_cell).mean()),
        constant_cell=best,
    )


def manifest_cells(
    manifest: Any, split: str, features: str = "colour", encoder: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """Features and cell indices of every cell of a manifest split.

    Args:
        manifest: A loaded manifest.
        split: The split.
        features: ``colour`` (:func:`colour_features`) or ``encoder`` (cached vectors).
        encoder: The encoder for ``features="encoder"``.
    """
    from agl_bench.data.areas import AreaStore

    areas = manifest.areas(split)
    if features == "encoder":
        from agl_bench.data.cache import EmbeddingCache

        emb = EmbeddingCache(encoder).cells(manifest, split, "observe")
        xs = [np.asarray(emb.area(a), dtype=np.float32).reshape(-1, encoder.dim) for a in areas]
    else:
        store = AreaStore(manifest, cache_size=2)
        xs = []
        for a in areas:
            cells = store.cells(a)
            xs.append(colour_features(cells.reshape(-1, *cells.shape[2:])))
    x = np.concatenate(xs)
    per_area = xs[0].shape[0]
    cell = np.tile(np.arange(per_area), len(xs))
    return x, cell
