"""Write ``docs/images/synthetic_examples.png``: a 2x3 mosaic of synthetic-world areas.

Each panel shows one generated 5x5 search area with its cell grid drawn, one highlighted cell
(the first one holding a landmark) and that cell's text description as the caption.

Usage (from the repository root)::

    python docs/make_synthetic_examples.py [--seeds 0 1 2 3 4 5] [--out PATH]
"""

from __future__ import annotations

import argparse
import io
import sys
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Rectangle
from PIL import Image

DOCS = Path(__file__).resolve().parent
DEFAULT_SEEDS = (0, 1, 2, 3, 4, 7)


def _pick_cell(cell_semantics: tuple[dict, ...]) -> int:
    """Index of the first cell with a landmark other than the market square (else 0)."""
    for k, sem in enumerate(cell_semantics):
        if any(lm["kind"] != "market square" for lm in sem["landmarks"]):
            return k
    return 0


def make_mosaic(seeds: tuple[int, ...], out: Path, grid: int = 5, cell_px: int = 64) -> Path:
    """Render the mosaic and save it as a palette PNG.

    Args:
        seeds: Six area seeds, one per panel.
        out: Output PNG path (parent folders are created).
        grid: Cells per side of each area.
        cell_px: Pixels per cell.

    Returns:
        The output path.
    """
    try:
        from agl_bench.worlds.synthetic import generate_area
    except ImportError:  # running from a source checkout without installing the package
        sys.path.insert(0, str(DOCS.parent))
        from agl_bench.worlds.synthetic import generate_area

    fig, axes = plt.subplots(2, 3, figsize=(13.5, 11.4), dpi=100)
    for ax, seed in zip(axes.ravel(), seeds, strict=True):
        area = generate_area(seed, grid=grid, cell_px=cell_px)
        size = grid * cell_px
        ax.imshow(area.image, interpolation="nearest", extent=(0, size, size, 0))
        for i in range(1, grid):
            ax.axhline(i * cell_px, color="white", lw=0.6, alpha=0.7)
            ax.axvline(i * cell_px, color="white", lw=0.6, alpha=0.7)
        k = _pick_cell(area.cell_semantics)
        row, col = divmod(k, grid)
        ax.add_patch(
            Rectangle(
                (col * cell_px, row * cell_px), cell_px, cell_px, fill=False, ec="yellow", lw=2.2
            )
        )
        sem = area.area_semantics
        ax.set_title(
            f"seed {seed}: {sem['water_mode']}, {sem['season']}  (cell r{row} c{col})",
            fontsize=10,
        )
        caption = textwrap.fill(area.cell_text[k], width=62)
        ax.text(0.5, -0.03, caption, transform=ax.transAxes, ha="center", va="top", fontsize=8.5)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.subplots_adjust(left=0.02, right=0.98, top=0.96, bottom=0.08, wspace=0.06, hspace=0.32)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    buf.seek(0)
    out.parent.mkdir(parents=True, exist_ok=True)
    # An adaptive 256-colour palette keeps the file small without visible loss.
    Image.open(buf).convert("RGB").quantize(colors=256, dither=Image.Dither.NONE).save(
        out, optimize=True
    )
    return out


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs=6, default=list(DEFAULT_SEEDS))
    parser.add_argument("--out", type=Path, default=DOCS / "images" / "synthetic_examples.png")
    args = parser.parse_args(argv)
    path = make_mosaic(tuple(args.seeds), args.out)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
