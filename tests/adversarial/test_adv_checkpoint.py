"""Hostile or damaged agent checkpoints: each is refused with a :class:`CheckpointError` before
anything large is allocated, anything is unpickled, or anything is fetched from the network."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path
from typing import Any

import pytest

from agl_bench.agents import make_agent
from agl_bench.agents.checkpoint import SHIPPED, load_last, read_config
from agl_bench.app.cli import main
from agl_bench.core.errors import CheckpointError


@pytest.fixture()
def ppo(tmp_path: Path) -> Path:
    folder = tmp_path / "ppo"
    shutil.copytree(SHIPPED / "ppo", folder)
    return folder


def edit_config(folder: Path, change: Any) -> None:
    doc = json.loads((folder / "config.json").read_text())
    change(doc)
    (folder / "config.json").write_text(json.dumps(doc))


def refused(folder: Path, match: str, agent: str = "ppo") -> None:
    with pytest.raises(CheckpointError, match=match):
        make_agent(agent, checkpoint=str(folder))


def test_the_copy_loads(ppo: Path) -> None:
    assert make_agent("ppo", checkpoint=str(ppo)).ckpt_config.grid == (5, 5)


def test_deeply_nested_config(ppo: Path) -> None:
    text = (ppo / "config.json").read_text().rstrip()
    (ppo / "config.json").write_text(text[:-1] + ', "x": ' + "[" * 50_000 + "]" * 50_000 + "}")
    refused(ppo, "nested")


def test_config_not_utf8(ppo: Path) -> None:
    (ppo / "config.json").write_bytes(b"\xff\xfe\x00garbage")
    refused(ppo, "cannot read")


def test_truncated_weights(ppo: Path) -> None:
    data = (ppo / "model.safetensors").read_bytes()
    (ppo / "model.safetensors").write_bytes(data[: len(data) // 3])
    refused(ppo, "not a readable safetensors file")


def test_disguised_weights(ppo: Path) -> None:
    (ppo / "model.safetensors").write_bytes(pickle.dumps({"w": list(range(100))}))
    refused(ppo, "not a readable safetensors file")


def test_weights_of_another_size(ppo: Path) -> None:
    edit_config(ppo, lambda d: d["model"].update(hidden=[128, 128, 128]))
    refused(ppo, "does not fit")


@pytest.mark.parametrize(
    "hidden", [[1_000_000, 1_000_000], [1e6, 1e6], [256.5], "abc", [0], [True], [64] * 100]
)
def test_absurd_layer_sizes_are_refused_before_building(ppo: Path, hidden: Any) -> None:
    edit_config(ppo, lambda d: d["model"].update(hidden=hidden))
    refused(ppo, r"model\.hidden")


def test_missing_model_key(ppo: Path) -> None:
    edit_config(ppo, lambda d: d.update(model={}))
    refused(ppo, "does not describe")


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("grid", [5.5, 5], "grid"),
        ("grid", [100_000, 100_000], "grid"),
        ("budget", 10**9, "budget"),
        ("budget", 10.5, "budget"),
        ("embed_dim", 1e9, "embed_dim"),
        ("encoder", ["default"], "encoder"),
    ],
)
def test_bad_header_fields(ppo: Path, key: str, value: Any, match: str) -> None:
    edit_config(ppo, lambda d: d.update({key: value}))
    refused(ppo, match)


@pytest.mark.parametrize(
    "encoder",
    ["openclip:ViT-B-32@openai", "openclip:ViT-B-32@/no/such/file.pt", "hf:some/model", "x.json"],
)
def test_a_remote_encoder_is_refused(ppo: Path, encoder: str) -> None:
    edit_config(ppo, lambda d: d.update(encoder=encoder))
    agent = make_agent("ppo", checkpoint=str(ppo))
    with pytest.raises(CheckpointError, match="not a local encoder"):
        agent.encoder()  # what `run` calls in setup, before any encoder is built


def test_a_remote_backbone_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "gomaa"
    shutil.copytree(SHIPPED / "gomaa", folder)
    edit_config(
        folder,
        lambda d: d["model"]["gasp"]["backbone"].update(pretrained="nobody-13/not-a-cached-model"),
    )
    refused(folder, "pretrained backbone", agent="gomaa")


class Payload:
    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (Path(self.marker),))  # type: ignore[attr-defined]


def test_a_poisoned_state_pt_is_refused_unrun(ppo: Path, tmp_path: Path) -> None:
    marker = tmp_path / "payload-ran"
    payload = Payload()
    payload.marker = str(marker)  # type: ignore[attr-defined]
    (ppo / "last").mkdir()
    (ppo / "last" / "state.pt").write_bytes(pickle.dumps({"model": payload}))
    (ppo / "last" / "progress.json").write_text("{}")
    with pytest.raises(CheckpointError, match="refused"):
        load_last(ppo)
    assert not marker.exists()
    (ppo / "last" / "state.pt").write_bytes(b"PK\x03\x04 truncated zip")
    with pytest.raises(CheckpointError, match="refused"):
        load_last(ppo)


def test_bad_progress_json(ppo: Path) -> None:
    import torch

    (ppo / "last").mkdir()
    torch.save({"w": torch.zeros(2)}, ppo / "last" / "state.pt")
    (ppo / "last" / "progress.json").write_text("[" * 100_000)
    with pytest.raises(CheckpointError, match=r"progress\.json"):
        load_last(ppo)


def test_cli_run_with_a_bad_checkpoint_says_so(
    ppo: Path, manifest_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = (ppo / "model.safetensors").read_bytes()
    (ppo / "model.safetensors").write_bytes(data[:1000])
    argv = ["run", "--agent", "ppo", "--checkpoint", str(ppo), "--manifest", str(manifest_path)]
    assert main([*argv, "--quiet", "--out", str(ppo.parent / "r.json")]) == 1
    err = capsys.readouterr().err
    assert "not a readable safetensors file" in err and "Traceback" not in err
    assert read_config(ppo).agent == "ppo"
