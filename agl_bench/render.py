"""Pictures: an episode's path over its area, and SR per distance with intervals."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from agl_bench.io import atomic_write_bytes
from agl_bench.protocol import Grid
from agl_bench.specs import Episode

START_COLOUR = (40, 200, 80)
GOAL_COLOUR = (230, 40, 40)
PATH_COLOUR = (255, 215, 0)


def draw_path(
    image: np.ndarray,
    grid: Grid,
    path: Sequence[int],
    episode: Episode,
    window: tuple[int, int] = (0, 0),
    area_cells: tuple[int, int] | None = None,
    scale: int = 1,
) -> np.ndarray:
    """The area image with the grid, the path (cell centres), the start and the goal.

    ``image`` is the whole area (its own cell grid may be larger than the agent's: ``window`` is
    the top-left cell of the agent's grid in it; ``area_cells`` its ``(rows, cols)``, default the
    agent's grid). Returns an RGB array.
    """
    area_rows, area_cols = area_cells or (grid.rows, grid.cols)
    h, w = image.shape[0] // area_rows, image.shape[1] // area_cols
    pil = Image.fromarray(image).convert("RGB")
    if scale != 1:
        pil = pil.resize((pil.width * scale, pil.height * scale), Image.Resampling.NEAREST)
        h, w = h * scale, w * scale
    draw = ImageDraw.Draw(pil, "RGBA")
    oy, ox = window[0] * h, window[1] * w
    for r in range(grid.rows + 1):
        draw.line([(ox, oy + r * h), (ox + grid.cols * w, oy + r * h)], fill=(255, 255, 255, 150))
    for c in range(grid.cols + 1):
        draw.line([(ox + c * w, oy), (ox + c * w, oy + grid.rows * h)], fill=(255, 255, 255, 150))

    def centre(cell: int) -> tuple[float, float]:
        r, c = divmod(int(cell), grid.cols)
        return ox + (c + 0.5) * w, oy + (r + 0.5) * h

    gy, gx = episode.goal
    draw.rectangle(
        [ox + gx * w + 2, oy + gy * h + 2, ox + (gx + 1) * w - 3, oy + (gy + 1) * h - 3],
        outline=GOAL_COLOUR,
        width=max(2, w // 16),
    )
    points = [centre(c) for c in path]
    if len(points) > 1:
        draw.line(points, fill=(*PATH_COLOUR, 230), width=max(2, w // 12), joint="curve")
    if w >= 40:  # step numbers where they fit: "0" at the start, "3,7" on a cell visited twice
        steps_at: dict[int, list[int]] = {}
        for t, cell in enumerate(path):
            steps_at.setdefault(int(cell), []).append(t)
        for cell, ts in steps_at.items():
            cx, cy = centre(cell)
            label = ",".join(str(t) for t in ts)
            box = draw.textbbox((0, 0), label)
            x, y = cx + w * 0.12, cy - h * 0.38
            draw.rectangle([x - 2, y - 1, x + box[2] + 2, y + box[3] + 2], fill=(0, 0, 0, 150))
            draw.text((x, y), label, fill=(255, 255, 255))
    radius = max(3, w // 8)
    sx, sy = centre(path[0]) if path else centre(episode.start[0] * grid.cols + episode.start[1])
    draw.ellipse([sx - radius, sy - radius, sx + radius, sy + radius], fill=START_COLOUR)
    if points:
        ex, ey = points[-1]
        draw.ellipse(
            [ex - radius / 2, ey - radius / 2, ex + radius / 2, ey + radius / 2], fill=PATH_COLOUR
        )
    return np.asarray(pil)


def save_episode_png(
    path: str | os.PathLike[str],
    image: np.ndarray,
    grid: Grid,
    record: dict[str, Any],
    episode: Episode,
    title: str,
    area_cells: tuple[int, int] | None = None,
) -> None:
    """Render one episode record to a PNG with a title and legend (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scale = max(1, 480 // max(image.shape[:2]))
    picture = draw_path(
        image, grid, record["path"], episode, episode.window, area_cells, scale=scale
    )
    fig, ax = plt.subplots(figsize=(6, 6.4), dpi=100)
    ax.imshow(picture)
    ax.set_axis_off()
    outcome = "success" if record["success"] else "failure"
    ax.set_title(
        f"{title}\n{episode.episode_id}: C={episode.distance}, {record['steps']} steps, {outcome}",
        fontsize=9,
    )
    from matplotlib.lines import Line2D

    def rgb(colour: tuple[int, int, int]) -> tuple[float, float, float]:
        return (colour[0] / 255, colour[1] / 255, colour[2] / 255)

    handles = [
        Line2D([], [], marker="o", ls="", color=rgb(START_COLOUR), label="start"),
        Line2D([], [], marker="s", ls="", mfc="none", color=rgb(GOAL_COLOUR), label="goal"),
        Line2D([], [], color=rgb(PATH_COLOUR), lw=2, label="path"),
    ]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=3, fontsize=8)
    _save_figure(fig, path)


def check_one_track(runs: Sequence[dict[str, Any]], names: Sequence[str] | None = None) -> None:
    """Raise :class:`~agl_bench.errors.AglError` when ``runs`` (results documents) are of more
    than one track: their scores are not comparable, so one figure or table never mixes them."""
    from agl_bench.errors import AglError
    from agl_bench.tracks import track_from

    labels = [track_from(doc.get("protocol")).label() for doc in runs]
    if len(set(labels)) > 1:
        names = list(names) if names is not None else [str(i) for i in range(len(runs))]
        which = ", ".join(f"{n}: {t}" for n, t in zip(names, labels, strict=True))
        raise AglError(
            f"these results are of different tracks ({which}); scores of different tracks are "
            f"not comparable, so plot each track in its own figure"
        )


def plot_sr(
    path: str | os.PathLike[str],
    runs: Sequence[dict[str, Any]],
    reference: dict[str, float] | None = None,
    blind: dict[str, float] | None = None,
    blind_exact: bool = True,
) -> None:
    """SR per distance with 95 % intervals, one line per results document.

    ``reference`` (the exact random-walk SR per C) is drawn as a black dashed line and ``blind``
    (the blind reference SR per C, string keys) as a red dashed line, labelled exact or a lower
    bound (``blind_exact``). Search-track runs (pooled SR) are drawn per bin of C instead
    (``metrics.per_bin``; ``reference`` and ``blind`` then keyed by bin label). All runs must be
    of one track (:func:`check_one_track`).
    """
    check_one_track(runs)
    from agl_bench.tracks import track_from

    if runs and track_from(runs[0].get("protocol")).pooled:
        _plot_bins(path, runs, reference, blind, blind_exact)
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4), dpi=110)
    for i, doc in enumerate(runs):
        per = doc["metrics"]["per_distance"]
        cs = sorted(int(c) for c in per)
        sr = np.array([per[str(c)]["sr"] for c in cs])
        lo = np.array([per[str(c)]["ci_low"] for c in cs])
        hi = np.array([per[str(c)]["ci_high"] for c in cs])
        offset = (i - (len(runs) - 1) / 2) * 0.06
        label = f"{doc['agent']['name']} (SR {doc['metrics']['sr']:.3f})"
        ax.errorbar(
            np.array(cs) + offset, sr, yerr=[sr - lo, hi - sr], marker="o", capsize=3, label=label
        )
    if reference:
        cs = sorted(int(c) for c in reference)
        ax.plot(cs, [reference[str(c)] for c in cs], "k--", lw=1, label="exact random walk")
    if blind:
        cs = sorted(int(c) for c in blind)
        label = "blind optimum (exact)" if blind_exact else "blind (lower bound)"
        ax.plot(cs, [blind[str(c)] for c in cs], "--", color="tab:red", lw=1.2, label=label)
    all_cs = sorted({int(c) for doc in runs for c in doc["metrics"]["per_distance"]})
    ax.set_xticks(all_cs)
    ax.set_xlabel("start-to-goal distance C")
    ax.set_ylabel("success ratio (95 % CI)")
    ax.set_ylim(0, 1.02)
    first = runs[0]
    ax.set_title(
        f"{first['dataset']['manifest_id']} / {first['dataset']['split']}, "
        f"B={first['protocol']['budget']}, {first['protocol']['modality']} goals",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save_figure(fig, path)


def _plot_bins(
    path: str | os.PathLike[str],
    runs: Sequence[dict[str, Any]],
    reference: dict[str, float] | None,
    blind: dict[str, float] | None,
    blind_exact: bool,
) -> None:
    """:func:`plot_sr` for search-track runs: pooled SR per bin of C, with intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels: list[str] = []
    for doc in runs:
        for label in doc["metrics"].get("per_bin") or {}:
            if label not in labels:
                labels.append(label)
    x_of = {label: i for i, label in enumerate(labels)}
    fig, ax = plt.subplots(figsize=(6.4, 4), dpi=110)
    for i, doc in enumerate(runs):
        per = doc["metrics"].get("per_bin") or {}
        keys = [b for b in labels if b in per]
        sr = np.array([per[b]["sr"] for b in keys])
        lo = np.array([per[b]["ci_low"] for b in keys])
        hi = np.array([per[b]["ci_high"] for b in keys])
        offset = (i - (len(runs) - 1) / 2) * 0.06
        xs = np.array([x_of[b] for b in keys]) + offset
        label = f"{doc['agent']['name']} (pooled SR {doc['metrics']['sr']:.3f})"
        ax.errorbar(xs, sr, yerr=[sr - lo, hi - sr], marker="o", capsize=3, label=label)
    for values, style, colour, name in (
        (reference, "--", "black", "exact random walk"),
        (blind, "--", "tab:red", "blind optimum (exact)" if blind_exact else "blind (lower bound)"),
    ):
        if values:
            keys = [b for b in labels if b in values]
            ax.plot(
                [x_of[b] for b in keys],
                [values[b] for b in keys],
                style,
                color=colour,
                lw=1.1,
                label=name,
            )
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels([f"C={b}" for b in labels])
    ax.set_xlabel("start-to-goal distance C (bins; SR pooled within each)")
    ax.set_ylabel("success ratio (95 % CI)")
    ax.set_ylim(0, 1.02)
    first = runs[0]
    ax.set_title(
        f"{first['dataset']['manifest_id']} / {first['dataset']['split']}, search track, "
        f"B={first['protocol']['budget']}, {first['protocol']['modality']} goals",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save_figure(fig, path)


def _save_figure(fig: Any, path: str | os.PathLike[str]) -> None:
    import io

    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
