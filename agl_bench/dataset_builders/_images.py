"""Pixels of the real-data builders: deterministic image bytes, per-cell fractions, and the size
policy (:class:`Fit`) that turns a scene into one square area."""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np

from agl_bench.core.errors import AglError
from agl_bench.dataset_builders._common import SceneError

IMAGE_FORMATS = {"jpeg": ".jpg", "png": ".png"}


# -- images ----------------------------------------------------------------------------------------
def encode_image(image: Any, fmt: str, quality: int) -> bytes:
    """Deterministic bytes of an RGB image (Pillow image or ``(H, W, 3)`` uint8 array): JPEG
    (4:2:0, no metadata) or PNG."""
    from PIL import Image

    buffer = io.BytesIO()
    pil = image if isinstance(image, Image.Image) else Image.fromarray(np.ascontiguousarray(image))
    if fmt == "jpeg":
        pil.save(buffer, format="JPEG", quality=int(quality), subsampling=2, optimize=False)
    elif fmt == "png":
        pil.save(buffer, format="PNG", compress_level=6)
    else:
        raise AglError(f"image format must be one of {sorted(IMAGE_FORMATS)}, got {fmt!r}")
    return buffer.getvalue()


def image_format_record(fmt: str, quality: int) -> dict[str, Any]:
    """How derived images are stored, as recorded in the manifest."""
    if fmt == "jpeg":
        return {"format": "jpeg", "quality": int(quality), "subsampling": "4:2:0"}
    return {"format": "png", "lossless": True}


def check_image_args(fmt: str, quality: int) -> None:
    if fmt not in IMAGE_FORMATS:
        raise AglError(f"--image-format must be one of {sorted(IMAGE_FORMATS)}, got {fmt!r}")
    if not 1 <= int(quality) <= 100:
        raise AglError(f"--quality must be 1..100, got quality={quality}")


def cell_fractions(mask: np.ndarray, rows: int, cols: int, cell_px: int) -> np.ndarray:
    """Per-cell mean of a ``(rows * cell_px, cols * cell_px)`` boolean mask, ``(rows, cols)``."""
    if not mask.any():
        return np.zeros((rows, cols))
    blocks = mask.reshape(rows, cell_px, cols, cell_px)
    counts = blocks.sum(axis=3, dtype=np.int64).sum(axis=1)
    return np.asarray(counts / float(cell_px * cell_px))


def r6(value: float) -> float:
    """Round a fraction for the manifest (stable text across platforms)."""
    return round(float(value), 6)


# -- size policy -----------------------------------------------------------------------------------
SIZE_POLICIES = ("crop", "resize")
MAX_UPSCALE = 2.0


@dataclass(frozen=True)
class Fit:
    """How a scene of ``source`` pixels becomes one square area of ``side`` pixels.

    ``crop``: the centred ``side x side`` window, pixels untouched; scenes with a side under
    ``side`` are too small. ``resize``: scaled (bicubic, aspect kept) so that the shorter side is
    ``side``, then the centred window; scenes that would need more than ``MAX_UPSCALE`` times
    enlargement are too small.
    """

    policy: str
    source: tuple[int, int]
    resized: tuple[int, int]
    offset: tuple[int, int]
    side: int

    def record(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "source_px": list(self.source),
            "resized_px": list(self.resized),
            "window": [self.offset[0], self.offset[1], self.side, self.side],
        }

    def image(self, image: np.ndarray) -> np.ndarray:
        """Apply to ``(H, W, 3)`` uint8 pixels (bicubic) or an ``(H, W)`` bool mask (nearest)."""
        from PIL import Image

        if self.resized != self.source:
            if image.dtype == bool:
                pil = Image.fromarray(image.astype(np.uint8) * 255)
                pil = pil.resize((self.resized[1], self.resized[0]), Image.Resampling.NEAREST)
                image = np.asarray(pil) > 127
            else:
                pil = Image.fromarray(np.ascontiguousarray(image))
                pil = pil.resize((self.resized[1], self.resized[0]), Image.Resampling.BICUBIC)
                image = np.asarray(pil)
        y, x = self.offset
        return np.ascontiguousarray(image[y : y + self.side, x : x + self.side])

    def pil(self, image: Any) -> Any:
        """Apply to a Pillow image (bicubic resize, then the centred window)."""
        from PIL import Image

        if self.resized != self.source:
            image = image.resize((self.resized[1], self.resized[0]), Image.Resampling.BICUBIC)
        y, x = self.offset
        if (y, x) == (0, 0) and image.size == (self.side, self.side):
            return image
        return image.crop((x, y, x + self.side, y + self.side))

    def transform(self, t: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
        """The affine transform of the area image, given the source image's."""
        a, b, c, d, e, f = t
        sy = self.source[0] / self.resized[0]
        sx = self.source[1] / self.resized[1]
        y0, x0 = self.offset
        # area pixel (x, y) -> source pixel ((x + x0) * sx, (y + y0) * sy)
        return (
            a * sx,
            b * sy,
            a * sx * x0 + b * sy * y0 + c,
            d * sx,
            e * sy,
            d * sx * x0 + e * sy * y0 + f,
        )

    def points(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Source pixel coordinates to area pixel coordinates."""
        sy = self.resized[0] / self.source[0]
        sx = self.resized[1] / self.source[1]
        return x * sx - self.offset[1], y * sy - self.offset[0]


def plan_fit(height: int, width: int, rows: int, cols: int, cell_px: int, policy: str) -> Fit:
    """The :class:`Fit` of a scene, or :class:`SceneError` when it is too small for the grid."""
    if rows != cols:
        raise AglError(f"real-data builders use square grids, got {rows}x{cols}")
    side = rows * cell_px
    if policy not in SIZE_POLICIES:
        raise AglError(f"size policy must be one of {SIZE_POLICIES}, got {policy!r}")
    too_small = (
        f"scene of {width}x{height} px is too small for a {rows}x{cols} grid of {cell_px} px "
        f"cells ({side}x{side} px) under --size-policy {policy}"
    )
    if policy == "crop":
        if min(height, width) < side:
            raise SceneError(f"{too_small}; --size-policy resize enlarges up to {MAX_UPSCALE:g}x")
        offset = ((height - side) // 2, (width - side) // 2)
        return Fit(policy, (height, width), (height, width), offset, side)
    scale = side / min(height, width)
    if scale > MAX_UPSCALE:
        raise SceneError(
            f"{too_small}: it would need {scale:.2f}x enlargement, more than the "
            f"{MAX_UPSCALE:g}x limit; use a smaller --cell-px or --grid"
        )
    if height <= width:
        resized = (side, max(side, round(width * scale)))
    else:
        resized = (max(side, round(height * scale)), side)
    offset = ((resized[0] - side) // 2, (resized[1] - side) // 2)
    return Fit(policy, (height, width), resized, offset, side)
