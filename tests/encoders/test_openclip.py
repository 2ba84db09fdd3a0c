"""The open_clip backend with a tiny model from a config dict, saved and loaded offline."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fakes import goal_texts

open_clip = pytest.importorskip("open_clip")
torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")

from agl_bench.app.cli import main  # noqa: E402
from agl_bench.core.errors import EncoderError  # noqa: E402
from agl_bench.data.manifest import load_manifest  # noqa: E402
from agl_bench.encoders.base import make_encoder  # noqa: E402
from agl_bench.encoders.openclip import OpenClipEncoder  # noqa: E402
from agl_bench.encoders.train import train_satellite  # noqa: E402

TINY = "agl-tiny-clip"
TINY_CFG: dict[str, Any] = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "patch_size": 8, "head_width": 16},
    "text_cfg": {"context_length": 24, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
}


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Register the tiny config and save random weights as a normal open_clip checkpoint."""
    folder = tmp_path_factory.mktemp("tiny-clip")
    (folder / f"{TINY}.json").write_text(json.dumps(TINY_CFG))
    open_clip.add_model_config(folder / f"{TINY}.json")
    torch.manual_seed(0)
    model = open_clip.create_model(TINY)
    path = folder / "tiny.pt"
    torch.save(model.state_dict(), path)
    return path


def _images(n: int, seed: int = 0, size: int = 24) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def test_pretrained_path_route(tiny_ckpt: Path) -> None:
    enc = OpenClipEncoder(TINY, pretrained=str(tiny_ckpt), device="cpu", batch_size=3)
    assert enc.dim == 32
    img = enc.encode_aerial(_images(5))
    txt = enc.encode_text(["a pond", "a church", "dense woodland"])
    assert img.shape == (5, 32) and txt.shape == (3, 32) and img.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(img, axis=1), 1, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(txt, axis=1), 1, atol=1e-5)
    again = make_encoder(f"openclip:{TINY}@{tiny_ckpt}", device="cpu")
    assert again.encoder_id == enc.encoder_id
    np.testing.assert_allclose(again.encode_aerial(_images(5)), img, atol=1e-5)
    # the loaded weights are the saved ones, not a fresh random init
    torch.manual_seed(1)
    fresh = OpenClipEncoder(TINY, device="cpu")
    assert fresh.encoder_id != enc.encoder_id
    half = OpenClipEncoder(TINY, pretrained=str(tiny_ckpt), device="cpu", half=True)
    assert half.encoder_id != enc.encoder_id


def test_local_dir_route(tiny_ckpt: Path, tmp_path: Path) -> None:
    from safetensors.torch import save_file

    folder = tmp_path / "clip-dir"
    folder.mkdir()
    (folder / "open_clip_config.json").write_text(json.dumps({"model_cfg": TINY_CFG}))
    state = torch.load(tiny_ckpt, weights_only=True)
    save_file({k: v.contiguous() for k, v in state.items()}, folder / "open_clip_model.safetensors")
    enc = make_encoder(f"openclip:local-dir:{folder}", device="cpu")
    ref = OpenClipEncoder(TINY, pretrained=str(tiny_ckpt), device="cpu")
    np.testing.assert_allclose(enc.encode_text(["a pond"]), ref.encode_text(["a pond"]), atol=1e-5)


def test_bad_pretrained_says_what_to_do(tiny_ckpt: Path) -> None:
    with pytest.raises(EncoderError, match="checkpoint file"):
        OpenClipEncoder(TINY, pretrained="no-such-tag", device="cpu")


def test_hf_vision_folder_as_satellite_tower(tiny_ckpt: Path, tmp_path: Path) -> None:
    transformers = pytest.importorskip("transformers")
    cfg = transformers.CLIPVisionConfig(
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=1,
        num_attention_heads=2,
        image_size=32,
        patch_size=8,
        projection_dim=32,
    )
    torch.manual_seed(0)
    transformers.CLIPVisionModelWithProjection(cfg).save_pretrained(tmp_path / "sat2cap")
    enc = make_encoder(f"openclip:{TINY}@{tiny_ckpt}?satellite={tmp_path / 'sat2cap'}", "cpu")
    plain = OpenClipEncoder(TINY, pretrained=str(tiny_ckpt), device="cpu")
    assert enc.encoder_id != plain.encoder_id
    a = enc.encode_aerial(_images(4))
    assert a.shape == (4, 32)
    assert not np.allclose(a, plain.encode_aerial(_images(4)), atol=1e-3)
    np.testing.assert_allclose(
        enc.encode_ground(_images(4)), plain.encode_ground(_images(4)), atol=1e-5
    )


def test_train_satellite_infonce_and_reload(tiny_ckpt: Path, tmp_path: Path) -> None:
    clip = OpenClipEncoder(TINY, pretrained=str(tiny_ckpt), device="cpu")
    aerial, ground = _images(64, 1, 32), _images(64, 2, 32)
    out = tmp_path / "sat.safetensors"
    summary = train_satellite(
        clip, aerial, ground, "ground", out, epochs=15, batch_size=32, lr=1e-3, progress=False
    )
    losses = [h["loss"] for h in summary["history"]]
    assert losses[-1] < losses[0]
    enc = make_encoder(f"openclip:{TINY}@{tiny_ckpt}?satellite={out}", device="cpu")
    a, g = enc.encode_aerial(aerial), enc.encode_ground(ground)
    top1 = float(((a @ g.T).argmax(1) == np.arange(64)).mean())
    assert top1 > 5 / 64  # far above chance on the training pairs
    with pytest.raises(EncoderError, match=r"not a (satellite tower|safetensors file)"):
        make_encoder(f"openclip:{TINY}@{tiny_ckpt}?satellite={tiny_ckpt}", device="cpu")


def test_cli_train_satellite_then_embed(
    tiny_ckpt: Path, enc_manifest_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sat.safetensors"
    rc = main(
        [
            "train-encoder",
            "satellite",
            "--model",
            TINY,
            "--pretrained",
            str(tiny_ckpt),
            "--manifest",
            str(enc_manifest_path),
            "--target",
            "text",
            "--epochs",
            "1",
            "--batch-size",
            "50",
            "--device",
            "cpu",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0 and out.is_file()
    spec = tmp_path / "sat.encoder.json"
    assert json.loads(spec.read_text())["satellite"] == "sat.safetensors"
    args = [
        "embed",
        "--manifest",
        str(enc_manifest_path),
        "--encoder",
        str(spec),
        "--split",
        "test",
        "--device",
        "cpu",
        "--quiet",
    ]
    assert main(args) == 0
    texts = goal_texts(load_manifest(enc_manifest_path), "test")
    out = capsys.readouterr().out  # cells + the episodes' goal texts
    assert f"items   {50 + len(texts)} encoded, 0 read from the cache" in out
    assert main(args) == 0
    assert f"items   0 encoded, {50 + len(texts)} read from the cache" in capsys.readouterr().out
