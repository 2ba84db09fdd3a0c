"""Pictures: an episode's path over its area; SR per distance (or per budget) with intervals.

Figures are written in the format of the file name's extension (``.png``, ``.pdf``, ``.svg``), at
300 dpi unless asked otherwise; see :func:`plot_results`.
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from PIL import Image, ImageDraw

from agl_bench.core.protocol import Grid
from agl_bench.core.specs import Episode
from agl_bench.data.io import atomic_write_bytes

if TYPE_CHECKING:
    from agl_bench.score.compare import RunInput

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
    _save_figure(fig, path, fmt="png", dpi=100)


# -- SR figures -----------------------------------------------------------------------------------
#: Figure formats, by file-name extension.
FIGURE_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
DEFAULT_DPI = 300
RANDOM_STYLE = {"color": "black", "ls": ":", "lw": 1.2}
BLIND_STYLE = {"color": "tab:red", "ls": "-.", "lw": 1.2}
PRIVILEGED_LS = "--"


def figure_format(path: str | os.PathLike[str]) -> str:
    """The format of a figure file from its extension; an :class:`AglError` for any other."""
    from agl_bench.core.errors import AglError

    suffix = Path(path).suffix.lower()
    if suffix not in FIGURE_FORMATS:
        known = ", ".join(FIGURE_FORMATS)
        got = f"extension {suffix!r}" if suffix else "no extension"
        raise AglError(
            f"--out {path}: {got}; figures are written as {known} (by extension), e.g. sr.pdf"
        )
    return FIGURE_FORMATS[suffix]


def _check_dpi(dpi: int) -> None:
    from agl_bench.core.errors import AglError

    if not 10 <= int(dpi) <= 2400:
        raise AglError(f"--dpi {dpi}: give a resolution between 10 and 2400 (default 300)")


@dataclass(frozen=True)
class PlotReport:
    """What :func:`plot_results` wrote: the file, its format and dpi, one setting label per
    panel, and the note saying why runs were split into panels (None for one panel)."""

    path: Path
    format: str
    dpi: int
    panels: tuple[str, ...]
    note: str | None


def check_one_track(runs: Sequence[dict[str, Any]], names: Sequence[str] | None = None) -> None:
    """Raise :class:`~agl_bench.core.errors.AglError` when ``runs`` (results documents) are of more
    than one track: their scores are not comparable, so one axes never mixes them."""
    from agl_bench.core.errors import AglError
    from agl_bench.core.tracks import track_from

    labels = [track_from(doc.get("protocol")).label() for doc in runs]
    if len(set(labels)) > 1:
        names = list(names) if names is not None else [str(i) for i in range(len(runs))]
        which = ", ".join(f"{n}: {t}" for n, t in zip(names, labels, strict=True))
        raise AglError(
            f"these results are of different tracks ({which}); scores of different tracks are "
            f"not comparable, so plot each track in its own figure (or use plot_results, which "
            f"draws one panel per setting)"
        )


def plot_results(
    runs: RunInput | Sequence[RunInput],
    out: str | os.PathLike[str],
    *,
    dpi: int = DEFAULT_DPI,
    reference: bool = True,
    names: Sequence[str] | None = None,
) -> PlotReport:
    """Draw results or budget-sweep files: SR with 95 % intervals, one panel per setting.

    Args:
        runs: A path, a results / sweep document (dict), or a sequence of them. Results files
            give SR per distance C (per bin of C, pooled, on the search track); sweep files
            (``agl-bench sweep --out``) give SR against the step budget B at fixed C.
        out: The figure; ``.png``, ``.pdf`` or ``.svg`` picks the format, any other extension
            is refused. Written atomically (temp file, then rename).
        dpi: Resolution (PNG pixels per inch, recorded in the file; raster parts of PDF/SVG).
        reference: Draw the exact random-walk SR (black, dotted) and the blind reference (red,
            dash-dot) of each panel's setting.
        names: Display names of the runs (default: file names; ``run 1``... for dicts); they
            tell apart runs whose legend labels would otherwise be identical.

    Runs of different settings (track, manifest, split, grid, budget, goal modality, distance
    set; results vs sweeps) are never drawn on one axes: each setting gets its own panel with
    its own references, and :attr:`PlotReport.note` says which settings differ. Privileged
    agents (``agent.privileged``, e.g. the oracle) are drawn dashed and labelled
    ``[privileged]``.
    """
    from agl_bench.score.compare import group_runs, load_runs, run_labels, split_note

    fmt = figure_format(out)
    _check_dpi(dpi)
    docs, run_names = load_runs(runs, names)
    labels = run_labels(docs, run_names)
    groups = group_runs(docs)
    note = split_note(groups, "panels")
    plt = _pyplot()
    n = len(groups)
    ncols = 1 if n == 1 else 2
    nrows = (n + ncols - 1) // ncols
    with plt.rc_context(_PAPER_STYLE):
        fig, axes = plt.subplots(
            nrows, ncols, figsize=(5.6 * ncols, 3.8 * nrows), squeeze=False, dpi=100
        )
        for k, group in enumerate(groups):
            ax = axes[k // ncols][k % ncols]
            members = [docs[i] for i in group.members]
            member_labels = [labels[i] for i in group.members]
            if group.setting.kind == "sweep":
                _draw_sweeps(ax, members, member_labels, reference)
            else:
                _draw_runs(ax, members, member_labels, reference)
            title = group.setting.label()
            if n > 1:
                title = f"({chr(ord('a') + k)}) {title}"
            ax.set_title(textwrap.fill(title, 70), fontsize=8)
        for k in range(n, nrows * ncols):
            axes[k // ncols][k % ncols].set_axis_off()
        if n > 1:
            fig.suptitle(
                "different settings, one panel each: scores are comparable within a panel only",
                fontsize=9,
            )
        fig.tight_layout()
        _save_figure(fig, out, fmt=fmt, dpi=dpi)
    return PlotReport(Path(out), fmt, int(dpi), tuple(g.setting.label() for g in groups), note)


def plot_sr(
    path: str | os.PathLike[str],
    runs: Sequence[dict[str, Any]],
    reference: dict[str, float] | None = None,
    blind: dict[str, float] | None = None,
    blind_exact: bool = True,
    dpi: int = DEFAULT_DPI,
) -> None:
    """SR per distance with 95 % intervals, one line per results document, on one axes.

    ``reference`` (the exact random-walk SR per C) and ``blind`` (the blind reference SR per C,
    string keys, labelled exact or a lower bound by ``blind_exact``) are drawn as given.
    Search-track runs (pooled SR) are drawn per bin of C (``metrics.per_bin``; ``reference`` and
    ``blind`` then keyed by bin label). All runs must be of one track (:func:`check_one_track`);
    :func:`plot_results` handles runs of several settings and finds the references itself.
    """
    check_one_track(runs)
    fmt = figure_format(path)
    _check_dpi(dpi)
    from agl_bench.score.compare import run_labels

    labels = run_labels(runs, [f"run {i + 1}" for i in range(len(runs))])
    plt = _pyplot()
    with plt.rc_context(_PAPER_STYLE):
        fig, ax = plt.subplots(figsize=(5.6, 3.8), dpi=100)
        refs = (reference, blind, blind_exact)
        _draw_runs(ax, runs, labels, True, refs)
        if runs:
            first = runs[0]
            ax.set_title(
                f"{first['dataset']['manifest_id']} / {first['dataset']['split']}, "
                f"B={first['protocol']['budget']}, {first['protocol']['modality']} goals",
                fontsize=8,
            )
        _save_figure(fig, path, fmt=fmt, dpi=dpi)


_PAPER_STYLE = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "pdf.fonttype": 42,  # TrueType in PDFs: text stays text (journals ask for it)
    "svg.fonttype": "none",  # SVG text as <text>, searchable and editable
    "svg.hashsalt": "agl-bench",  # stable ids: the same runs give the same SVG
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _references(doc: Mapping[str, Any]) -> tuple[dict[str, float], dict[str, float], bool]:
    """The exact random-walk and blind references of a results document, per C (or per bin of
    C on a pooled track), as ``show`` prints them (:func:`agl_bench.score.tables.blind_of`)."""
    from agl_bench.core.tracks import track_from
    from agl_bench.score.tables import blind_of

    ref = doc.get("reference") or {}
    try:
        blind = blind_of(doc)
    except (KeyError, TypeError, ValueError):  # a document without a full protocol block
        return dict(ref.get("random_walk_sr") or {}), {}, True
    if track_from(doc.get("protocol")).pooled:
        return (
            dict(ref.get("random_walk_sr_bins") or {}),
            dict(blind.get("bins") or {}),
            bool(blind["exact"]),
        )
    return dict(ref.get("random_walk_sr") or {}), dict(blind["sr"]), bool(blind["exact"])


def _errorbar(
    ax: Any, xs: Any, metrics: Sequence[Mapping[str, Any]], label: str, dashed: bool, colour: Any
) -> None:
    sr = np.array([float(m["sr"]) for m in metrics])
    lo = np.array([float(m.get("ci_low", m["sr"])) for m in metrics])
    hi = np.array([float(m.get("ci_high", m["sr"])) for m in metrics])
    ax.errorbar(
        xs,
        sr,
        yerr=[np.maximum(sr - lo, 0), np.maximum(hi - sr, 0)],
        marker="s" if dashed else "o",
        ms=4,
        capsize=3,
        lw=1.3,
        ls=PRIVILEGED_LS if dashed else "-",
        color=colour,
        label=label,
    )


def _draw_runs(
    ax: Any,
    runs: Sequence[Mapping[str, Any]],
    labels: Sequence[str],
    reference: bool,
    given: tuple[Any, Any, bool] | None = None,
) -> None:
    """One axes of results documents of one setting: SR per C (per bin of C when pooled)."""
    from agl_bench.core.tracks import track_from
    from agl_bench.score.compare import privileged

    pooled = bool(runs) and track_from(runs[0].get("protocol")).pooled
    key = "per_bin" if pooled else "per_distance"
    keys: list[str] = []
    for doc in runs:
        keys += [k for k in doc["metrics"].get(key) or {} if k not in keys]
    if not pooled:
        keys.sort(key=int)
    x_of = {k: (i if pooled else int(k)) for i, k in enumerate(keys)}
    colours = _colours(len(runs))
    spread = 0.06 if pooled else 0.08
    for i, (doc, label) in enumerate(zip(runs, labels, strict=True)):
        per = doc["metrics"].get(key) or {}
        ks = [k for k in keys if k in per]
        offset = (i - (len(runs) - 1) / 2) * spread
        which = "pooled SR" if pooled else "SR"
        text = f"{label} ({which} {float(doc['metrics']['sr']):.3f})"
        xs = np.array([x_of[k] for k in ks], dtype=float) + offset
        _errorbar(ax, xs, [per[k] for k in ks], text, privileged(doc), colours[i])
    if reference and runs:
        rw, bl, exact = given if given is not None else _references(runs[0])
        _reference_lines(ax, keys, x_of, rw or {}, bl or {}, exact)
    if pooled:
        ax.set_xticks(range(len(keys)))
        ax.set_xticklabels([f"C={k}" for k in keys])
        ax.set_xlabel("start-to-goal distance C (bins; SR pooled within each)")
    else:
        ax.set_xticks([int(k) for k in keys])
        ax.set_xlabel("start-to-goal distance C")
    _finish_axes(ax)


def _draw_sweeps(
    ax: Any, sweeps: Sequence[Mapping[str, Any]], labels: Sequence[str], reference: bool
) -> None:
    """One axes of budget sweeps of one setting: SR against the step budget B at fixed C."""
    from agl_bench.score.compare import privileged

    colours = _colours(len(sweeps))
    budgets: list[int] = []
    refs: dict[str, Mapping[str, Any]] = {}
    for i, (doc, label) in enumerate(zip(sweeps, labels, strict=True)):
        entries = sorted(doc["sweep"], key=lambda e: int(e["budget"]))
        for e in entries:
            refs.setdefault(str(int(e["budget"])), e)
            if int(e["budget"]) not in budgets:
                budgets.append(int(e["budget"]))
        offset = (i - (len(sweeps) - 1) / 2) * 0.12
        xs = np.array([int(e["budget"]) for e in entries], dtype=float) + offset
        _errorbar(ax, xs, [e["metrics"] for e in entries], label, privileged(doc), colours[i])
    budgets.sort()
    keys = [str(b) for b in budgets]
    if reference:
        rw = {k: float(e["random_walk_sr"]) for k, e in refs.items() if "random_walk_sr" in e}
        bl = {k: float(e["blind_sr"]) for k, e in refs.items() if e.get("blind_sr") is not None}
        exact = all(bool(e.get("blind_exact", True)) for e in refs.values())
        _reference_lines(ax, keys, {k: int(k) for k in keys}, rw, bl, exact)
    ax.set_xticks(budgets)
    distance = sweeps[0].get("distance") if sweeps else "?"
    ax.set_xlabel(f"step budget B (start-to-goal distance C={distance})")
    _finish_axes(ax)


def _reference_lines(
    ax: Any,
    keys: Sequence[str],
    x_of: Mapping[str, float],
    random_walk: Mapping[str, float],
    blind: Mapping[str, float],
    exact: bool,
) -> None:
    blind_name = "blind optimum (exact)" if exact else "blind (lower bound)"
    for values, style, name in (
        (random_walk, RANDOM_STYLE, "random walk (exact)"),
        (blind, BLIND_STYLE, blind_name),
    ):
        ks = [k for k in keys if k in values]
        if ks:
            ax.plot([x_of[k] for k in ks], [float(values[k]) for k in ks], label=name, **style)


def _colours(n: int) -> list[Any]:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _finish_axes(ax: Any) -> None:
    ax.set_ylabel("success ratio (95 % CI)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    refs = {"random walk (exact)", "blind optimum (exact)", "blind (lower bound)"}
    order = sorted(range(len(labels)), key=lambda i: labels[i] in refs)  # runs first (stable)
    ax.legend([handles[i] for i in order], [labels[i] for i in order], loc="best", framealpha=0.85)


def _save_figure(
    fig: Any, path: str | os.PathLike[str], fmt: str = "png", dpi: int = DEFAULT_DPI
) -> None:
    import io

    import matplotlib.pyplot as plt

    metadata: dict[str, Any] = {"pdf": {"CreationDate": None}, "svg": {"Date": None}}.get(fmt, {})
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format=fmt, dpi=dpi, bbox_inches="tight", metadata=metadata)
    finally:
        plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
