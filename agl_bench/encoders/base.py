"""The encoder interface and registry: aerial patches, ground photos and text in, unit vectors of
one shared space out.

Every encoder maps

* aerial patches: ``(n, h, w, 3)`` uint8 arrays,
* ground-level photos: ``(n, h, w, 3)`` uint8 arrays,
* text: a sequence of strings,

to ``(n, dim)`` float32 rows of unit length in one space, so that a goal of any modality can be
compared with the patch under the agent by a dot product. Encoders batch internally, run on CPU or
GPU and may compute in half precision. :attr:`Encoder.encoder_id` is a hash of everything that can
change a vector (backend, configuration, weights, precision); the embedding cache keys on it.

Encoders are named by a *spec* string, resolved by :func:`make_encoder`:

* ``default``: the embedded encoder for the synthetic world, shipped inside the package;
* ``openclip:MODEL@PRETRAINED``: an open_clip model; ``PRETRAINED`` is a tag (downloaded when
  online), a checkpoint file, or omitted with ``MODEL = local-dir:FOLDER``. Add
  ``?satellite=PATH`` for a separate satellite tower (a file written by
  ``agl-bench train-encoder satellite``, or a transformers ``CLIPVisionModelWithProjection``
  folder);
* a path to an encoder JSON file ``{"encoder": NAME, ...keyword arguments}``.

Built-in backends are listed as lazy targets, so listing them imports no torch.
"""

from __future__ import annotations

import abc
import contextlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

import numpy as np

from agl_bench.core.errors import AglError, EncoderError
from agl_bench.core.registry import Registry

#: Encoder backends by name; targets are imported only when used.
ENCODERS: Registry[Any] = Registry("encoder")
ENCODERS.add(
    "default",
    "agl_bench.encoders.default:DefaultEncoder",
    "embedded synthetic-world encoder: small CNN + frozen all-MiniLM-L6-v2 (offline)",
)
ENCODERS.add(
    "openclip",
    "agl_bench.encoders.openclip:OpenClipEncoder",
    "any open_clip model (tag, checkpoint or local-dir), optional satellite tower",
)

DEFAULT_ENCODER = "default"
MODALITIES = ("aerial", "ground", "text")


class Encoder(abc.ABC):
    """Maps aerial patches, ground photos and text into one space of unit vectors.

    Subclasses implement the three ``encode_*`` methods, :attr:`dim` and :meth:`config`.
    """

    #: Registry name of the backend.
    name: str = "encoder"

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Length of every vector."""

    @property
    @abc.abstractmethod
    def encoder_id(self) -> str:
        """A hex hash of everything that can change a vector (config, weights, precision)."""

    @abc.abstractmethod
    def config(self) -> dict[str, Any]:
        """JSON description of the encoder (recorded in caches and results)."""

    @abc.abstractmethod
    def encode_aerial(self, patches: np.ndarray) -> np.ndarray:
        """``(n, h, w, 3)`` uint8 aerial patches to ``(n, dim)`` float32 unit vectors."""

    @abc.abstractmethod
    def encode_ground(self, photos: np.ndarray) -> np.ndarray:
        """``(n, h, w, 3)`` uint8 ground-level photos to ``(n, dim)`` float32 unit vectors."""

    @abc.abstractmethod
    def encode_text(self, texts: Sequence[str]) -> np.ndarray:
        """Strings to ``(n, dim)`` float32 unit vectors."""

    def encode(self, items: Any, modality: str) -> np.ndarray:
        """Encode goals (or patches) of ``modality``: ``aerial``, ``ground`` or ``text``."""
        if modality == "aerial":
            return self.encode_aerial(check_images(items, "aerial patches"))
        if modality == "ground":
            return self.encode_ground(check_images(items, "ground photos"))
        if modality == "text":
            texts = [items] if isinstance(items, str) else list(items)
            bad = [type(t).__name__ for t in texts if not isinstance(t, str)]
            if bad:
                raise EncoderError(f"text goals must be strings, got {bad[0]}; pass a list of str")
            return self.encode_text(texts)
        raise EncoderError(
            f"modality must be one of {', '.join(MODALITIES)}, got modality={modality!r}"
        )

    def describe(self) -> str:
        return f"{self.name} ({self.encoder_id[:12]}, dim {self.dim})"


def check_images(images: Any, what: str) -> np.ndarray:
    """``images`` as a ``(n, h, w, 3)`` uint8 array (a single ``(h, w, 3)`` image is promoted)."""
    arr = np.asarray(images)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise EncoderError(f"{what} must be (n, h, w, 3) arrays, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise EncoderError(f"{what} must be uint8 RGB (0..255), got dtype {arr.dtype}")
    return arr


def parse_spec(spec: str) -> tuple[str, str, dict[str, str]]:
    """Split ``NAME[:ARG][?key=value&...]`` into ``(name, arg, options)``."""
    text, _, query = spec.partition("?")
    name, _, arg = text.partition(":")
    options = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=False))
    return name.strip(), arg.strip(), options


def make_encoder(
    spec: str | None = None,
    device: str | None = None,
    half: bool = False,
    batch_size: int = 256,
) -> Encoder:
    """Build an encoder from a spec string (see the module docs) or an encoder JSON file.

    Args:
        spec: ``default`` (the default), ``openclip:MODEL@PRETRAINED[?satellite=PATH]``, or the
            path of a JSON file ``{"encoder": NAME, ...}``.
        device: ``cpu``, ``cuda``, ``cuda:1``... (default: CUDA when available, else CPU).
        half: Compute in float16 (on CPU: bfloat16 is not used; float16 only where supported).
        batch_size: Items per forward pass.
    """
    spec = spec or DEFAULT_ENCODER
    encoder = _make(spec, device, half, batch_size)
    # What the evaluator needs to build the same encoder itself (evaluate.py, "vectors"): it
    # never computes vectors with an agent's encoder object beyond the agent's own observations.
    # (An encoder class with __slots__ cannot take it: the evaluator then cannot rebuild it.)
    with contextlib.suppress(AttributeError):
        encoder.build_args = {  # type: ignore[attr-defined]
            "spec": spec,
            "device": device,
            "half": bool(half),
            "batch_size": int(batch_size),
        }
    return encoder


def _make(spec: str, device: str | None, half: bool, batch_size: int) -> Encoder:
    if batch_size < 1:
        raise EncoderError(f"batch_size must be >= 1, got batch_size={batch_size}")
    common: dict[str, Any] = {"device": device, "half": half, "batch_size": batch_size}
    path = Path(spec).expanduser()
    if spec.endswith(".json") and path.is_file():
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise EncoderError(f"cannot read encoder file {path}: {exc}") from None
        if not isinstance(doc, dict) or "encoder" not in doc:
            raise EncoderError(
                f'encoder file {path} must hold a JSON object with an "encoder" key, e.g. '
                '{"encoder": "openclip", "model": "ViT-B-16", "pretrained": "openai"}'
            )
        kwargs = {k: v for k, v in doc.items() if k != "encoder"}
        for key in ("satellite", "pretrained", "weights"):
            value = kwargs.get(key)
            if isinstance(value, str) and value and not Path(value).is_absolute():
                candidate = path.parent / value
                if candidate.exists():
                    kwargs[key] = str(candidate)
        cls = _backend(str(doc["encoder"]))
        return cls(**kwargs, **common)
    name, arg, options = parse_spec(spec)
    cls = _backend(name)
    return cls.from_spec(arg, options, **common)


def _backend(name: str) -> Any:
    try:
        return ENCODERS.get(name)
    except AglError as exc:
        if name in ENCODERS:
            raise EncoderError(str(exc)) from exc
        raise


def l2_normalise(x: np.ndarray) -> np.ndarray:
    """Rows of ``x`` scaled to unit length (zero rows stay zero), as float32."""
    x = np.asarray(x, dtype=np.float32)
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)
