"""open_clip backend: a CLIP model for ground photos and text, and a satellite tower for aerial
patches.

``OpenClipEncoder(model, pretrained)`` accepts any open_clip model name with

* a pretrained tag (``ViT-B-16`` + ``openai``; downloaded once when online, then cached),
* a checkpoint file (``pretrained="/path/ckpt.safetensors"``, the normal open_clip route), or
* ``model="local-dir:/path"``: a folder with ``open_clip_config.json`` and the weights.

The tokenizer is the model's own. Aerial patches go through ``satellite`` when given: a file
written by ``agl-bench train-encoder satellite`` (a copy of the CLIP image tower trained with
InfoNCE against the frozen CLIP image tower on co-located ground/aerial pairs), or a transformers
``CLIPVisionModelWithProjection`` folder (Sat2Cap-style). Without one, aerial patches go through
the CLIP image tower itself (zero-shot).

Spec form: ``openclip:MODEL@PRETRAINED?satellite=PATH``, e.g.
``openclip:ViT-B-16@openai?satellite=sat.safetensors`` or ``openclip:local-dir:/models/clip``.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.core.errors import EncoderError
from agl_bench.encoders._torch import (
    PIP_CLIP,
    batched,
    compute_dtype,
    images_to_tensor,
    module_sha256,
    pick_device,
    require,
)
from agl_bench.encoders.base import Encoder

torch = require("torch")

OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)


def _size(value: Any) -> tuple[int, int]:
    if isinstance(value, int):
        return (value, value)
    return (int(value[0]), int(value[1]))


class OpenClipEncoder(Encoder):
    """An open_clip model, with an optional separate satellite tower.

    Args:
        model: open_clip model name (``ViT-B-16``), or ``local-dir:FOLDER``.
        pretrained: Pretrained tag or checkpoint file (ignored with ``local-dir:``).
        satellite: Satellite tower: a ``train-encoder satellite`` safetensors file or a
            transformers CLIP vision folder. None: aerial patches use the CLIP image tower.
        device: Torch device (default: CUDA when available, else CPU).
        half: Run in float16.
        batch_size: Items per forward pass.
        cache_dir: Where open_clip keeps downloaded weights.
    """

    name = "openclip"

    def __init__(
        self,
        model: str,
        pretrained: str | None = None,
        satellite: str | Path | None = None,
        device: str | None = None,
        half: bool = False,
        batch_size: int = 256,
        cache_dir: str | None = None,
    ) -> None:
        open_clip = require("open_clip", PIP_CLIP, "the open_clip encoder")
        self.device = pick_device(device)
        self.half = bool(half)
        self.dtype = compute_dtype(self.device, self.half)
        self.batch_size = int(batch_size)
        self.model_name = model
        self.pretrained = pretrained or None
        if self.pretrained and Path(self.pretrained).expanduser().is_file():
            self.pretrained = str(Path(self.pretrained).expanduser())
        try:
            clip = open_clip.create_model(
                model, pretrained=self.pretrained, device=self.device, cache_dir=cache_dir
            )
        except (RuntimeError, ValueError, FileNotFoundError, OSError) as exc:
            hint = (
                "a pretrained tag is downloaded on first use and needs the network once; "
                "offline, pass a checkpoint file (pretrained=PATH) or model='local-dir:FOLDER'"
            )
            known = ", ".join(open_clip.list_models()[:8])
            raise EncoderError(
                f"open_clip cannot create model={model!r} pretrained={pretrained!r}: {exc}. "
                f"({hint}; model names look like {known}, ...)"
            ) from None
        self.model = clip.eval()
        cfg = open_clip.get_model_preprocess_cfg(clip)
        self.image_size = _size(cfg.get("size", getattr(clip.visual, "image_size", 224)))
        self.mean = tuple(cfg.get("mean", OPENAI_MEAN))
        self.std = tuple(cfg.get("std", OPENAI_STD))
        self.tokenizer = open_clip.get_tokenizer(model)
        with torch.inference_mode():
            probe = self.model.encode_text(self.tokenizer(["a"]).to(self.device))
        self._dim = int(probe.shape[-1])
        self.satellite_path = Path(satellite).expanduser() if satellite else None
        self.satellite: Any = None
        self.sat_size, self.sat_mean, self.sat_std = self.image_size, self.mean, self.std
        if self.satellite_path is not None:
            self._load_satellite(self.satellite_path)
        if self.half:
            self.model.half()
            if self.satellite is not None:
                self.satellite.half()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self._id = module_sha256(
            self.model,
            extra=json.dumps(
                {
                    "backend": self.name,
                    "model": model,
                    "half": self.half,
                    "preprocess": [self.image_size, self.mean, self.std, "bicubic-antialias"],
                    "satellite": module_sha256(self.satellite) if self.satellite else None,
                    "sat_preprocess": [self.sat_size, self.sat_mean, self.sat_std],
                },
                sort_keys=True,
            ),
        )

    @classmethod
    def from_spec(cls, arg: str, options: dict[str, str], **common: Any) -> OpenClipEncoder:
        if not arg:
            raise EncoderError(
                "the openclip encoder needs a model: openclip:MODEL@PRETRAINED, e.g. "
                "openclip:ViT-B-16@openai or openclip:local-dir:/path/to/folder"
            )
        if arg.startswith("local-dir:"):
            model, pretrained = arg, None
        else:
            model, _, pretrained_s = arg.partition("@")
            pretrained = pretrained_s or options.get("pretrained") or None
        return cls(model, pretrained, options.get("satellite") or None, **common)

    # -- satellite tower ---------------------------------------------------------------------------
    def _load_satellite(self, path: Path) -> None:
        from agl_bench.encoders.hf_vision import HFVisionTower, is_hf_vision_folder

        if is_hf_vision_folder(path):
            tower: Any = HFVisionTower(path)
            self.sat_size = (tower.image_size, tower.image_size)
            self.sat_mean, self.sat_std = tuple(tower.mean), tuple(tower.std)
        elif path.is_file():
            tower = load_satellite_file(path, self.model)
        else:
            raise EncoderError(
                f"satellite={str(path)!r} is neither a file written by `agl-bench train-encoder "
                f"satellite` nor a transformers CLIPVisionModelWithProjection folder"
            )
        tower = tower.to(self.device).eval()
        for p in tower.parameters():
            p.requires_grad_(False)
        with torch.inference_mode():
            x = torch.zeros(1, 3, *self.sat_size, device=self.device)
            out_dim = int(tower(x).shape[-1])
        if out_dim != self._dim:
            raise EncoderError(
                f"satellite tower {path} outputs {out_dim}-d vectors but {self.model_name} embeds "
                f"into {self._dim}-d; use a tower trained for this CLIP model"
            )
        self.satellite = tower

    # -- Encoder API -------------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        return self._dim

    @property
    def encoder_id(self) -> str:
        return self._id

    @property
    def pretrained_label(self) -> str | None:
        if self.pretrained and Path(self.pretrained).is_file():
            return Path(self.pretrained).name
        return self.pretrained

    def config(self) -> dict[str, Any]:
        return {
            "encoder": self.name,
            "model": self.model_name,
            "pretrained": self.pretrained_label,
            "satellite": str(self.satellite_path) if self.satellite_path else None,
            "half": self.half,
            "dim": self.dim,
        }

    def preprocess(self, images: np.ndarray, dtype: Any = None) -> Any:
        """CLIP image-tower input tensor for ``(n, h, w, 3)`` uint8 images."""
        return images_to_tensor(
            images, self.image_size, self.mean, self.std, self.device, dtype or self.dtype
        )

    def preprocess_aerial(self, images: np.ndarray, dtype: Any = None) -> Any:
        return images_to_tensor(
            images, self.sat_size, self.sat_mean, self.sat_std, self.device, dtype or self.dtype
        )

    def encode_aerial(self, patches: np.ndarray) -> np.ndarray:
        if self.satellite is None:
            return self.encode_ground(patches)
        tower = self.satellite
        return batched(
            lambda b: tower(self.preprocess_aerial(b)),
            patches,
            len(patches),
            self.batch_size,
            self.dim,
        )

    def encode_ground(self, photos: np.ndarray) -> np.ndarray:
        return batched(
            lambda b: self.model.encode_image(self.preprocess(b)),
            photos,
            len(photos),
            self.batch_size,
            self.dim,
        )

    def encode_text(self, texts: Sequence[str]) -> np.ndarray:
        texts = list(texts)
        return batched(
            lambda b: self.model.encode_text(self.tokenizer(list(b)).to(self.device)),
            texts,
            len(texts),
            self.batch_size,
            self.dim,
        )


def load_satellite_file(path: Path, clip: Any) -> Any:
    """A copy of ``clip.visual`` with the weights of a ``train-encoder satellite`` file."""
    from safetensors import safe_open

    from agl_bench.encoders.train import SATELLITE_FORMAT

    st = require("safetensors.torch")
    try:
        with safe_open(str(path), framework="pt") as handle:
            meta = dict(handle.metadata() or {})
    except Exception as exc:  # safetensors raises its own error types
        raise EncoderError(f"{path} is not a safetensors file: {exc}") from None
    if meta.get("format") != SATELLITE_FORMAT:
        raise EncoderError(
            f"{path} is not a satellite tower (metadata format={meta.get('format')!r}); write one "
            f"with `agl-bench train-encoder satellite`"
        )
    tower = copy.deepcopy(clip.visual)
    missing, unexpected = tower.load_state_dict(st.load_file(str(path)), strict=False)
    if missing or unexpected:
        info = json.loads(meta.get("info", "{}"))
        raise EncoderError(
            f"satellite tower {path} was trained for model={info.get('model')!r} and does not fit "
            f"this CLIP image tower (missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    return tower
