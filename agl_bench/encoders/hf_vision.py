"""A transformers ``CLIPVisionModelWithProjection`` folder as a satellite tower.

The public GOMAA-Geo code loads its Sat2Cap satellite encoder this way. The folder holds
``config.json`` and the weights (``model.safetensors`` or ``pytorch_model.bin``), and optionally a
``preprocessor_config.json`` whose ``image_mean``, ``image_std`` and crop size are used.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from agl_bench.core.errors import EncoderError
from agl_bench.encoders._torch import PIP_CLIP, require

torch = require("torch")
Module: Any = torch.nn.Module

OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)


def is_hf_vision_folder(path: str | Path) -> bool:
    """True for a folder whose ``config.json`` describes a CLIP vision model."""
    p = Path(path)
    config = p / "config.json"
    if not (p.is_dir() and config.is_file()):
        return False
    try:
        doc = json.loads(config.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return False
    archs = " ".join(doc.get("architectures") or [])
    return doc.get("model_type") in ("clip_vision_model", "clip") or "CLIPVision" in archs


class HFVisionTower(Module):
    """``CLIPVisionModelWithProjection`` whose forward returns the projected image embeddings.

    Attributes:
        image_size: Input side in pixels.
        mean, std: Normalisation of the inputs.
    """

    def __init__(self, folder: str | Path) -> None:
        super().__init__()
        transformers = require("transformers", PIP_CLIP, "a transformers satellite tower")
        self.folder = Path(folder)
        if not is_hf_vision_folder(self.folder):
            raise EncoderError(
                f"{self.folder} is not a transformers CLIP vision folder (needs config.json with "
                f"model_type clip_vision_model); save one with "
                f"CLIPVisionModelWithProjection.save_pretrained(folder)"
            )
        try:
            self.model = transformers.CLIPVisionModelWithProjection.from_pretrained(
                str(self.folder)
            )
        except (OSError, ValueError) as exc:
            raise EncoderError(f"cannot load the CLIP vision folder {self.folder}: {exc}") from None
        cfg = self.model.config
        self.image_size = int(cfg.image_size)
        self.mean: tuple[float, ...] = OPENAI_MEAN
        self.std: tuple[float, ...] = OPENAI_STD
        pre = self.folder / "preprocessor_config.json"
        if pre.is_file():
            doc = json.loads(pre.read_text(encoding="utf-8"))
            self.mean = tuple(doc.get("image_mean", self.mean))
            self.std = tuple(doc.get("image_std", self.std))
            crop = doc.get("crop_size")
            if isinstance(crop, dict):
                crop = crop.get("height") or crop.get("shortest_edge")
            if isinstance(crop, int):
                self.image_size = crop
        self.output_dim = int(cfg.projection_dim)

    def forward(self, x: Any) -> Any:
        return self.model(pixel_values=x).image_embeds
