"""Encoder interface, specs and CLI wiring (no torch needed)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from fakes import FakeEncoder

from agl_bench.app.cli import build_parser
from agl_bench.core.errors import EncoderError, NotFoundError
from agl_bench.encoders.base import ENCODERS, check_images, l2_normalise, make_encoder, parse_spec


def test_parse_spec() -> None:
    assert parse_spec("default") == ("default", "", {})
    assert parse_spec("openclip:ViT-B-16@openai?satellite=/x/s.safetensors") == (
        "openclip",
        "ViT-B-16@openai",
        {"satellite": "/x/s.safetensors"},
    )
    assert parse_spec("openclip:local-dir:/m") == ("openclip", "local-dir:/m", {})


def test_registry_lists_backends_lazily() -> None:
    assert {"default", "openclip"} <= set(ENCODERS.names())
    with pytest.raises(NotFoundError, match="Did you mean 'openclip'"):
        make_encoder("openclp:ViT-B-16")


def test_encode_checks_inputs() -> None:
    enc = FakeEncoder()
    with pytest.raises(EncoderError, match="uint8"):
        enc.encode(np.zeros((2, 8, 8, 3), dtype=np.float32), "aerial")
    with pytest.raises(EncoderError, match=r"\(n, h, w, 3\)"):
        enc.encode(np.zeros((2, 8, 8), dtype=np.uint8), "aerial")
    with pytest.raises(EncoderError, match="modality"):
        enc.encode(["x"], "sonar")
    assert enc.encode("one text", "text").shape == (1, 8)
    assert check_images(np.zeros((8, 8, 3), np.uint8), "x").shape == (1, 8, 8, 3)
    np.testing.assert_allclose(np.linalg.norm(l2_normalise(np.ones((3, 4))), axis=1), 1)


def test_encoder_json_file(tmp_path) -> None:
    bad = tmp_path / "enc.json"
    bad.write_text('{"model": "x"}')
    with pytest.raises(EncoderError, match='"encoder" key'):
        make_encoder(str(bad))


def test_cli_has_commands_with_examples() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ("embed", "train-encoder"):
        help_text = sub.choices[name].format_help()  # type: ignore[union-attr]
        assert "examples:" in help_text


def test_commands_module_imports_nothing_heavy() -> None:
    code = (
        "import sys, agl_bench.app.cli, agl_bench.app.encoder_commands, agl_bench.encoders.base, "
        "agl_bench.data.cache, agl_bench.run.wrappers; agl_bench.app.cli.build_parser(); "
        "print(sorted(m for m in ('torch', 'open_clip', 'transformers') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
