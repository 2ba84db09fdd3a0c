"""A picture of a belief agent's posterior over one episode (``agl-bench render --posterior``).

The episode is run again through the batched evaluator with ``record=True``, on the cached
vectors the run used (the agents are deterministic and an episode's numbers do not depend on its
batch, so the path is the one the results file holds, which is checked); each panel shows
the posterior over the goal's cell before one move, over the area image, with the path so far, the
agent's cell and the goal's.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.core.specs import Episode
from agl_bench.score.results import EpisodeRecord

BELIEF_AGENTS = ("belief", "belief-noprior", "belief-nolikelihood", "belief-greedy")


def posterior_frames(
    agent: Any,
    manifest: Any,
    split: str,
    episode: Episode,
    budget: int,
    modality: str = "aerial",
    distances: Sequence[int] | None = None,
) -> tuple[EpisodeRecord, list[tuple[int, np.ndarray]]]:
    """Run ``episode`` once with a recording belief agent: ``(record, frames)``, one frame
    ``(cell, posterior)`` per move. ``distances``: the run's distance set (it shapes the track
    prior; default the manifest's), so that the episode is the one of that run."""
    from agl_bench.run.evaluate import evaluate

    agent.record = True
    run = evaluate(
        agent,
        manifest,
        split=split,
        budget=budget,
        distances=tuple(distances) if distances else tuple(manifest.distances),
        modality=modality,
        trials=1,
        mode="batched",
        episodes=[episode],
    )
    return run.records[0], list(agent.frames[0])


def save_posterior_png(
    path: str | os.PathLike[str],
    image: np.ndarray,
    grid: Grid,
    record: dict[str, Any],
    episode: Episode,
    frames: list[tuple[int, np.ndarray]],
    title: str,
    area_cells: tuple[int, int] | None = None,
) -> None:
    """Draw the posterior of every step (panels in reading order) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agl_bench.score.render import _save_figure

    if not frames:
        raise AglError(f"episode {episode.episode_id} has no step to draw")
    area_rows, area_cols = area_cells or (grid.rows, grid.cols)
    h, w = image.shape[0] // area_rows, image.shape[1] // area_cols
    oy, ox = episode.window[0] * h, episode.window[1] * w
    crop = image[oy : oy + grid.rows * h, ox : ox + grid.cols * w]
    cols = min(5, len(frames))
    rows = math.ceil(len(frames) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols, 2.5 * rows + 0.6), dpi=100)
    axes = np.atleast_1d(axes).reshape(rows, cols)
    visited = [int(c) for c in record["path"]]
    gy, gx = episode.goal
    for k, ax in enumerate(axes.ravel()):
        ax.set_axis_off()
        if k >= len(frames):
            continue
        cell, mass = frames[k]
        ax.imshow(crop, extent=(0, grid.cols, grid.rows, 0), alpha=0.55)
        heat = np.ma.masked_where(mass <= 0, mass).reshape(grid.rows, grid.cols)
        ax.imshow(
            heat,
            extent=(0, grid.cols, grid.rows, 0),
            cmap="magma",
            alpha=0.75,
            vmin=0,
            vmax=float(mass.max()) or 1.0,
        )
        so_far = visited[: k + 1]
        ys = [c // grid.cols + 0.5 for c in so_far]
        xs = [c % grid.cols + 0.5 for c in so_far]
        ax.plot(xs, ys, color="gold", lw=1.5)
        ax.plot([xs[0]], [ys[0]], "o", color="limegreen", ms=5)
        r, c = divmod(cell, grid.cols)
        ax.plot([c + 0.5], [r + 0.5], "o", color="cyan", ms=5)
        ax.add_patch(
            plt.Rectangle((gx + 0.08, gy + 0.08), 0.84, 0.84, fill=False, ec="red", lw=1.5)
        )
        mode = int(np.argmax(mass))
        at_goal = float(mass[gy * grid.cols + gx])
        ax.set_title(f"step {k}: P(goal) {at_goal:.2f}, mode {divmod(mode, grid.cols)}", fontsize=7)
    outcome = "success" if record["success"] else "failure"
    fig.suptitle(
        f"{title}\n{episode.episode_id}: C={episode.distance}, {record['steps']} steps, {outcome}"
        f"\ncolour: posterior over the goal's cell (scaled per panel); red box: goal; cyan: the"
        f" agent; green: start; gold: path so far",
        fontsize=8,
    )
    _save_figure(fig, path, fmt="png", dpi=100)
