"""``agl-bench export``: a Hugging Face DatasetDict that ``datasets.load_from_disk`` reads back."""

from __future__ import annotations

import io
import json
from pathlib import Path

import datasets
import numpy as np
import pytest

from agl_bench.areas import read_image
from agl_bench.cli import main
from agl_bench.dataset_builders.export import export_manifest
from agl_bench.dataset_builders.mmgag import MmgagBuilder
from agl_bench.dataset_builders.xbd import XbdBuilder
from agl_bench.errors import AglError
from agl_bench.manifest import load_manifest


@pytest.fixture(scope="module")
def mmgag_manifest(mmgag_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path, _ = MmgagBuilder(source=str(mmgag_data), cell_px=32).build(
        tmp_path_factory.mktemp("mm"), progress=False
    )
    return path


def _pixels(image: object) -> np.ndarray:
    return np.asarray(image.convert("RGB"))  # type: ignore[attr-defined]


def test_export_mmgag_round_trip(mmgag_manifest: Path, tmp_path: Path) -> None:
    export_manifest(mmgag_manifest, tmp_path / "hf", progress=False)
    dd = datasets.load_from_disk(str(tmp_path / "hf"))
    m = load_manifest(mmgag_manifest)
    assert set(dd) == {"test_areas", "test_episodes", "ground_photos"}
    assert dd["test_areas"].num_rows == 3 and dd["test_episodes"].num_rows == 75
    row = dd["test_areas"][0]
    area = m.areas("test")[row["area_id"]]
    assert len(row["patches"]) == 121 and row["image"] is None
    assert np.array_equal(_pixels(row["patches"][60]), read_image(m, area.patches[60]))
    assert json.loads(row["meta"]) == area.meta
    ep = dd["test_episodes"][0]
    first = m.episodes("test")[0]
    assert ep["window"] == list(first.window) and ep["text"] == first.text
    assert ep["ground"] in dd["ground_photos"]["path"]
    assert m.sha256 in dd["test_areas"].info.description
    assert json.loads((tmp_path / "hf" / "agl_manifest.json").read_text())["sha256"] == m.sha256


def test_export_xbd_keeps_goal_images(xbd_data: Path, tmp_path: Path, capsys) -> None:
    path, _ = XbdBuilder(source=str(xbd_data), cell_px=20).build(tmp_path / "m", progress=False)
    assert main(["export", str(path), "--to", str(tmp_path / "hf"), "--quiet"]) == 0
    assert "exported" in capsys.readouterr().out
    dd = datasets.load_from_disk(str(tmp_path / "hf"))
    row = dd["test_areas"][0]
    m = load_manifest(path)
    area = m.areas("test")[row["area_id"]]
    assert np.array_equal(_pixels(row["goal_image"]), read_image(m, area.goal_image or ""))
    assert row["patches"] is None and dd["val_episodes"].num_rows == 25
    assert "train_episodes" not in dd


def test_export_refuses_a_non_empty_folder(mmgag_manifest: Path, tmp_path: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "keep.txt").write_text("x")
    with pytest.raises(AglError, match="--overwrite"):
        export_manifest(mmgag_manifest, tmp_path / "busy", progress=False)
    export_manifest(mmgag_manifest, tmp_path / "busy", overwrite=True, progress=False)
    assert not (tmp_path / "busy" / "keep.txt").exists()
    buffer = io.StringIO()
    print(datasets.load_from_disk(str(tmp_path / "busy")), file=buffer)
    assert "test_areas" in buffer.getvalue()
