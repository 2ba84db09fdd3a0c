"""Torch helpers shared by the encoder backends (imported only by them)."""

from __future__ import annotations

import hashlib
import importlib
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from agl_bench.core.errors import EXTRA_INSTALL, DependencyError, EncoderError

PIP_ENCODERS = EXTRA_INSTALL["agents"]  # the one pip line of the agents extra
PIP_CLIP = 'pip install "agl-bench[clip]"'


def require(module: str, pip: str = PIP_ENCODERS, what: str = "the encoders") -> Any:
    """Import ``module`` or raise :class:`DependencyError` holding the pip command."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise DependencyError(
            f"{what} need the Python package {module!r}, which cannot be imported ({exc}); "
            f"install it with: {pip}"
        ) from None


def torch_module() -> Any:
    return require("torch")


def pick_device(device: str | None) -> Any:
    """``device`` as a torch device; None picks CUDA when available, else CPU."""
    torch = torch_module()
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise EncoderError(
            f"device={device!r} is not a torch device ({exc}); use cpu or cuda"
        ) from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise EncoderError(
            f"device={device!r} asked for CUDA, which this torch cannot use; use cpu"
        )
    return dev


def compute_dtype(device: Any, half: bool, exact: bool = False) -> Any:
    """float16 with ``half``; else float64 with ``exact`` (vectors that round to the same float16
    on every CPU, thread count and batch: docs/protocol.md, "Reproducibility"), else float32."""
    torch = torch_module()
    if half:
        return torch.float16
    return torch.float64 if exact else torch.float32


def images_to_tensor(
    images: np.ndarray,
    size: tuple[int, int],
    mean: Sequence[float],
    std: Sequence[float],
    device: Any,
    dtype: Any,
) -> Any:
    """``(n, h, w, 3)`` uint8 to a normalised ``(n, 3, H, W)`` tensor resized to ``size``."""
    torch = torch_module()
    import torch.nn.functional as F

    arr = np.ascontiguousarray(images)
    if not arr.flags.writeable:  # read-only cells and memory maps: torch wants writable memory
        arr = arr.copy()
    x = torch.from_numpy(arr).to(device)
    # float64 throughout for a float64 model: resizing sums products, which SIMD kernels may fuse.
    work = torch.float64 if dtype == torch.float64 else torch.float32
    x = x.permute(0, 3, 1, 2).to(work).div_(255.0)
    if tuple(x.shape[-2:]) != tuple(size):
        x = F.interpolate(x, size=tuple(size), mode="bicubic", align_corners=False, antialias=True)
        x = x.clamp_(0.0, 1.0)
    m = torch.tensor(mean, device=device, dtype=work).view(1, 3, 1, 1)
    s = torch.tensor(std, device=device, dtype=work).view(1, 3, 1, 1)
    return ((x - m) / s).to(dtype)


def batched(fn: Callable[[Any], Any], items: Any, n: int, batch_size: int, dim: int) -> np.ndarray:
    """Run ``fn`` on slices of ``items`` (inference mode); stack unit-length float32 rows."""
    torch = torch_module()
    if n == 0:
        return np.zeros((0, dim), dtype=np.float32)
    out = []
    with torch.inference_mode():
        for start in range(0, n, batch_size):
            z = fn(items[start : start + batch_size])
            if z.dtype != torch.float64:  # float64 stays so until the rows are unit vectors
                z = z.float()
            z = torch.nn.functional.normalize(z, dim=-1)
            out.append(z.cpu().numpy())
    return np.concatenate(out).astype(np.float32, copy=False)


def tensors_sha256(named: Iterable[tuple[str, Any]], extra: str = "") -> str:
    """sha256 over names, dtypes, shapes and bytes of tensors (sorted by name)."""
    torch = torch_module()
    digest = hashlib.sha256(extra.encode("utf-8"))
    for name, tensor in sorted(named, key=lambda kv: kv[0]):
        t = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def module_sha256(module: Any, extra: str = "") -> str:
    items = list(module.state_dict().items())
    return tensors_sha256(items, extra)
