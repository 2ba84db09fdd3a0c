"""Export a manifest as a Hugging Face ``datasets.DatasetDict`` (``save_to_disk`` format).

The DatasetDict holds, per split of the manifest:

* ``<split>_areas``: one row per area: ``area_id``, ``scene``, ``split``, ``cells``, ``cell_px``,
  ``origin``, ``image`` and ``goal_image`` (``datasets.Image``, None when absent), ``patches``
  (a list of images, for MM-GAG), ``cell_text`` and ``meta`` (the area's JSON facts, as text);
* ``<split>_episodes``: the fixed evaluation episodes (``episode_id``, ``area_id``, ``start``,
  ``goal``, ``distance``, ``window``, ``ground``, ``text``);
* ``ground_photos``, when episodes have ground-level goals: ``path`` (as in ``ground``) and
  ``image``.

The manifest's ``manifest.json`` is copied beside it as ``agl_manifest.json`` and its id and
sha256 are in every dataset's description. ``datasets.load_from_disk(DIR)`` reads it back.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from agl_bench.dataset_builders._common import HF_INSTALL, require
from agl_bench.errors import AglError
from agl_bench.manifest import MANIFEST_FILE, Manifest, load_manifest

ROWS_PER_WRITE = 8  # rows buffered before Arrow writes them: keeps memory flat for big images


def _image(manifest: Manifest, relpath: str | None) -> dict[str, Any] | None:
    if relpath is None:
        return None
    return {"bytes": manifest.file(relpath).read_bytes(), "path": relpath}


def _area_rows(path: str, split: str) -> Iterator[dict[str, Any]]:
    manifest = load_manifest(path)
    for area in manifest.areas(split).values():
        yield {
            "area_id": area.area_id,
            "scene": area.scene,
            "split": area.split,
            "cells": list(area.cells),
            "cell_px": list(area.cell_px),
            "origin": list(area.origin),
            "image": _image(manifest, area.image),
            "goal_image": _image(manifest, area.goal_image),
            "patches": [_image(manifest, p) for p in area.patches] if area.patches else None,
            "cell_text": list(area.cell_text) if area.cell_text else None,
            "meta": json.dumps(area.meta, sort_keys=True, ensure_ascii=False),
        }


def _episode_rows(path: str, split: str) -> Iterator[dict[str, Any]]:
    for ep in load_manifest(path).episodes(split):
        yield {
            "episode_id": ep.episode_id,
            "area_id": ep.area_id,
            "start": list(ep.start),
            "goal": list(ep.goal),
            "distance": ep.distance,
            "window": list(ep.window),
            "ground": ep.ground,
            "text": ep.text,
        }


def _ground_rows(path: str, relpaths: list[str]) -> Iterator[dict[str, Any]]:
    manifest = load_manifest(path)
    for rel in relpaths:
        yield {"path": rel, "image": _image(manifest, rel)}


def export_manifest(
    manifest: str | Path | Manifest, to: str | Path, overwrite: bool = False, progress: bool = True
) -> Any:
    """Write the manifest as a DatasetDict under ``to``; returns the DatasetDict (read back).

    Raises:
        AglError: ``to`` exists and is not empty (pass ``overwrite``).
    """
    datasets = require("datasets", HF_INSTALL, "exporting to Hugging Face datasets")
    m = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    target = Path(to).expanduser()
    if target.exists() and any(target.iterdir()) and not overwrite:
        raise AglError(f"--to {target} exists and is not empty; pass --overwrite or another folder")
    if not progress:
        datasets.disable_progress_bars()
    pair = datasets.List(datasets.Value("int32"), length=2)
    area_features = datasets.Features(
        {
            "area_id": datasets.Value("string"),
            "scene": datasets.Value("string"),
            "split": datasets.Value("string"),
            "cells": pair,
            "cell_px": pair,
            "origin": pair,
            "image": datasets.Image(),
            "goal_image": datasets.Image(),
            "patches": datasets.List(datasets.Image()),
            "cell_text": datasets.List(datasets.Value("string")),
            "meta": datasets.Value("string"),
        }
    )
    episode_features = datasets.Features(
        {
            "episode_id": datasets.Value("string"),
            "area_id": datasets.Value("string"),
            "start": pair,
            "goal": pair,
            "distance": datasets.Value("int32"),
            "window": pair,
            "ground": datasets.Value("string"),
            "text": datasets.Value("string"),
        }
    )
    info = datasets.DatasetInfo(
        description=f"agl-bench manifest {m.id} (sha256 {m.sha256}), dataset {m.dataset}",
    )
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".agl-export-", dir=target.parent) as tmp:
        cache = str(Path(tmp) / "cache")
        parts: dict[str, Any] = {}
        grounds: set[str] = set()
        path = str(m.path)

        def make(gen: Any, features: Any, kwargs: dict[str, Any]) -> Any:
            return datasets.Dataset.from_generator(
                gen,
                features=features,
                cache_dir=cache,
                gen_kwargs=kwargs,
                writer_batch_size=ROWS_PER_WRITE,
                info=info.copy(),
            )

        for split, split_info in m.splits.items():
            parts[f"{split}_areas"] = make(
                _area_rows, area_features, {"path": path, "split": split}
            )
            if split_info.episodes:
                parts[f"{split}_episodes"] = make(
                    _episode_rows, episode_features, {"path": path, "split": split}
                )
                grounds.update(e.ground for e in m.episodes(split) if e.ground)
        if grounds:
            parts["ground_photos"] = make(
                _ground_rows,
                datasets.Features({"path": datasets.Value("string"), "image": datasets.Image()}),
                {"path": path, "relpaths": sorted(grounds)},
            )
        staged = Path(tmp) / "out"
        datasets.DatasetDict(parts).save_to_disk(str(staged))
        shutil.copyfile(m.path / MANIFEST_FILE, staged / "agl_manifest.json")
        if target.exists():
            shutil.rmtree(target)
        shutil.move(str(staged), str(target))
    return datasets.load_from_disk(str(target))


def push_to_hub(local: str | Path, repo_id: str, private: bool = False) -> str:
    """Push an exported DatasetDict to the hub; a clear error when offline or refused."""
    datasets = require("datasets", HF_INSTALL, "pushing to the Hugging Face hub")
    dd = datasets.load_from_disk(str(local))
    try:
        dd.push_to_hub(repo_id, private=private)
    except Exception as exc:  # offline, no token, refused: the hub has many error types
        raise AglError(
            f"cannot push to the hub repository {repo_id!r} ({type(exc).__name__}: {exc}); check "
            f"the network, HF_HUB_OFFLINE, and `hf auth login`. The export itself is in {local}"
        ) from None
    return f"https://huggingface.co/datasets/{repo_id}"
