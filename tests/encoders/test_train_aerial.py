"""``train-encoder default --target aerial``: the default encoder's image tower trained on
(observed cell, goal cell) pairs of a manifest without cell texts (Masa, xBD)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from agl_bench.agents.checkpoint import check_local_encoder
from agl_bench.app.cli import main
from agl_bench.core.errors import CheckpointError, EncoderError
from agl_bench.data.areas import AreaStore
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.masa import MasaBuilder
from agl_bench.encoders.base import make_encoder
from agl_bench.encoders.train import default_target, view_pairs

FIXTURE = Path(__file__).resolve().parents[1] / "dataset_builders" / "data" / "masa" / "data.py"


@pytest.fixture(scope="module")
def masa_search(tmp_path_factory: pytest.TempPathFactory) -> Manifest:
    spec = importlib.util.spec_from_file_location("agl_fixture_masa_enc", FIXTURE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    root = tmp_path_factory.mktemp("masa-enc")
    source = module.generate(root / "src")["official"]
    path, _ = MasaBuilder(source=str(source), track="search", cell_px=12).build(
        root / "out", progress=False
    )
    return load_manifest(path)


def test_pairs_are_the_observed_and_goal_views(masa_search: Manifest) -> None:
    assert default_target(masa_search) == "aerial"
    pairs = view_pairs(masa_search, "train", max_areas=2)
    assert pairs.observe.shape == (2, 64, 12, 12, 3) == pairs.goal.shape
    first = AreaStore(masa_search).cells(pairs.area_ids[0])
    assert np.array_equal(pairs.observe[0], first.reshape(64, 12, 12, 3))
    assert np.array_equal(pairs.goal, pairs.observe)  # Masa: goals are the observed patches


def test_train_writes_an_aerial_encoder_that_refuses_text(
    masa_search: Manifest, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "enc.safetensors"
    argv = ["train-encoder", "default", "--manifest", str(masa_search.path), "--epochs", "1"]
    assert main([*argv, "--max-areas", "2", "--out", str(out), "--quiet", "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "(observed cell, goal cell) pairs" in printed and "chance 0.016" in printed
    encoder = make_encoder(f"default:{out}", device="cpu")
    assert encoder.info["target"] == "aerial"  # type: ignore[attr-defined]
    assert encoder.info["train_pairs"] == 128 and len(encoder.info["history"]) == 1  # type: ignore[attr-defined]
    cells = AreaStore(masa_search).cells(next(iter(masa_search.areas("test"))))
    vectors = encoder.encode_aerial(cells.reshape(64, 12, 12, 3))
    assert vectors.shape == (64, encoder.dim) and np.isfinite(vectors).all()
    with pytest.raises(EncoderError, match="trained on aerial pairs only"):
        encoder.encode_text(["a roof"])
    assert not list(tmp_path.glob(".*tmp"))
    # A target that does not exist is refused by the parser, and nothing is written.
    with pytest.raises(SystemExit):
        main([*argv, "--target", "texts", "--out", str(tmp_path / "x.safetensors")])
    assert not (tmp_path / "x.safetensors").exists()


def test_a_checkpoint_may_name_a_local_default_weights_file(tmp_path: Path) -> None:
    weights = tmp_path / "enc.safetensors"
    weights.write_bytes(b"x")

    class Config:
        encoder = f"default:{weights}"

    check_local_encoder(Config(), "ck")  # type: ignore[arg-type]
    Config.encoder = "default"
    check_local_encoder(Config(), "ck")  # type: ignore[arg-type]
    Config.encoder = f"default:{tmp_path / 'missing.safetensors'}"
    with pytest.raises(CheckpointError, match="not a local encoder"):
        check_local_encoder(Config(), "ck")  # type: ignore[arg-type]
