"""Export a manifest as a Hugging Face dataset: one config per table, standard split names, a card.

The export is a folder in the Hub's layout, which ``datasets`` reads in both usual ways::

    <to>/
        README.md            # the dataset card: licence, citation, version, builder, sha256
        agl_manifest.json    # the manifest's manifest.json, as built
        areas/               # config "areas": a DatasetDict (save_to_disk) of train/validation/test
        episodes/            # config "episodes": the fixed evaluation episodes (validation/test)
        ground_photos/       # config "ground_photos", when episodes have ground-level goals

``datasets.load_from_disk("<to>/areas")`` gives the areas' DatasetDict, and
``datasets.load_dataset("<to>", "areas")`` reads the same Arrow files through the card's
``configs`` (as from the Hub after ``--push-to-hub``, which uploads the folder as it is).
Manifest splits map to the standard names ``train``, ``validation`` (the manifest's ``val``)
and ``test``, and every split's ``Dataset.split`` reports its name.

Tables:

* ``areas``: ``area_id``, ``scene``, ``split`` (the manifest's split name), ``cells``,
  ``cell_px``, ``origin``, ``image`` (the observed area, whole), ``goal_image`` (where goals are
  cut from another image, as for xBD; else None), ``patches`` (the observed cells, row-major:
  the stored patch files where the dataset has them, as for MM-GAG, else each cell cut from
  ``image`` and stored as lossless PNG, so the synthetic world has them too; ``patches=False``
  leaves cut cells out), ``cell_text`` and ``meta`` (the area's facts as nested features,
  inferred from every area's record);
* ``episodes``: ``episode_id``, ``area_id``, ``start``, ``goal``, ``distance``, ``window``,
  ``ground``, ``text``;
* ``ground_photos``: ``path`` (as in ``episodes.ground``) and ``image``.

Every split's ``DatasetInfo`` holds the version (``<manifest version>.0.0``), the licence, the
citation and the homepage that the dataset's builder states (``licence``, ``licence_id``,
``citation``, ``homepage`` on the builder class).
"""

from __future__ import annotations

import io
import json
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agl_bench._version import __version__
from agl_bench.core.errors import AglError
from agl_bench.data.manifest import MANIFEST_FILE, Manifest, load_manifest
from agl_bench.dataset_builders._common import HF_INSTALL, require

ROWS_PER_WRITE = 8  # rows buffered before Arrow writes them: keeps memory flat for big images
#: Manifest split -> the standard split name of the export.
SPLIT_NAMES = {"train": "train", "val": "validation", "test": "test"}
SPLIT_ORDER = ("train", "validation", "test")
CARD_FILE = "README.md"
#: Written into every export: ``--overwrite`` replaces only a folder that holds it.
EXPORT_MARKER = ".agl-bench-export.json"


@dataclass(frozen=True)
class DatasetMeta:
    """Licence, citation and homepage of a manifest's dataset, from its builder class."""

    licence: str
    licence_id: str
    citation: str
    homepage: str


def dataset_meta(manifest: Manifest) -> DatasetMeta:
    """The builder's ``licence`` / ``licence_id`` / ``citation`` / ``homepage``; ``unknown``
    licence for a builder that is not installed or states none."""
    from agl_bench.data.datasets import DATASETS

    name = str((manifest.doc.get("builder") or {}).get("name") or manifest.dataset)
    try:
        builder = DATASETS.get(name)
    except AglError:
        builder = None
    licence = getattr(builder, "licence", "")
    return DatasetMeta(
        licence=licence or f"unknown: the builder {name!r} states no licence",
        licence_id=getattr(builder, "licence_id", "") or "unknown",
        citation=getattr(builder, "citation", ""),
        homepage=getattr(builder, "homepage", ""),
    )


def export_split(split: str) -> str:
    """The export's name of a manifest split: ``val`` -> ``validation``, others unchanged."""
    return SPLIT_NAMES.get(split, split)


# -- meta: nested features inferred from the records -----------------------------------------------
def _clean(value: Any) -> Any:
    """Empty objects become None (Arrow has no struct without fields); the rest unchanged."""
    if isinstance(value, Mapping):
        out = {str(k): _clean(v) for k, v in value.items()}
        return out or None
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def meta_feature(metas: list[Any]) -> tuple[Any, str | None]:
    """The ``datasets`` feature of the areas' ``meta`` (nested structs, lists and values, as
    Arrow infers them over every record), and None; or, where the records disagree on a
    field's type, ``Value("string")`` (JSON text) and the reason."""
    import datasets
    import pyarrow as pa

    try:
        arrow_type = pa.array([_clean(m) for m in metas]).type
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        return datasets.Value("string"), f"fields of mixed types ({exc})"
    if not pa.types.is_struct(arrow_type):
        return datasets.Value("string"), "meta is not an object in every area"
    feature = datasets.Features.from_arrow_schema(pa.schema([("meta", arrow_type)]))["meta"]
    return feature, None


# -- rows ------------------------------------------------------------------------------------------
def _image(manifest: Manifest, relpath: str | None) -> dict[str, Any] | None:
    if relpath is None:
        return None
    return {"bytes": manifest.file(relpath).read_bytes(), "path": relpath}


def _png(pixels: Any) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG", compress_level=6)
    return buffer.getvalue()


def _area_rows(path: str, split: str, patches: bool, meta_json: bool) -> Iterator[dict[str, Any]]:
    from agl_bench.data.areas import AreaStore

    manifest = load_manifest(path)
    store = AreaStore(manifest, cache_size=1)
    for area in manifest.areas(split).values():
        if area.patches:
            cells: list[dict[str, Any] | None] | None = [_image(manifest, p) for p in area.patches]
        elif patches:
            grid = store.cells(area.area_id)
            rows, cols = area.cells
            cells = [
                {"bytes": _png(grid[r, c]), "path": f"{area.area_id}/cell_{r}_{c}.png"}
                for r in range(rows)
                for c in range(cols)
            ]
        else:
            cells = None
        meta = _clean(area.meta)
        yield {
            "area_id": area.area_id,
            "scene": area.scene,
            "split": area.split,
            "cells": list(area.cells),
            "cell_px": list(area.cell_px),
            "origin": list(area.origin),
            "image": _image(manifest, area.image),
            "goal_image": _image(manifest, area.goal_image),
            "patches": cells,
            "cell_text": list(area.cell_text) if area.cell_text else None,
            "meta": json.dumps(area.meta, sort_keys=True, ensure_ascii=False)
            if meta_json
            else meta,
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


# -- the export ------------------------------------------------------------------------------------
def export_manifest(
    manifest: str | Path | Manifest,
    to: str | Path,
    overwrite: bool = False,
    progress: bool = True,
    patches: bool = True,
) -> dict[str, Any]:
    """Write the manifest under ``to`` in the Hub's layout (module docstring).

    Args:
        manifest: A manifest folder or a loaded manifest.
        to: The export folder; written in a temporary sibling, then renamed into place.
        overwrite: Replace ``to`` when it exists and is not empty.
        progress: ``datasets``' progress bars.
        patches: Cut areas stored whole into per-cell PNG patches (``False``: ``patches`` is
            None for them; stored patch files, as MM-GAG's, are always kept).

    Returns:
        ``{config: DatasetDict}``, read back from ``to`` with ``datasets.load_from_disk``.

    Raises:
        AglError: ``to`` exists and is not empty (pass ``overwrite``).
    """
    datasets = require("datasets", HF_INSTALL, "exporting to Hugging Face datasets")
    m = manifest if isinstance(manifest, Manifest) else load_manifest(manifest)
    target = Path(to).expanduser()
    check_export_target(target, m, overwrite)
    if not progress:
        datasets.disable_progress_bars()
    meta = dataset_meta(m)
    splits = sorted(
        m.splits,
        key=lambda s: SPLIT_ORDER.index(export_split(s)) if export_split(s) in SPLIT_ORDER else 9,
    )
    metas = [a.meta for s in splits for a in m.areas(s).values()]
    meta_type, meta_note = meta_feature(metas)
    pair = datasets.List(datasets.Value("int32"), length=2)
    features = {
        "areas": datasets.Features(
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
                "meta": meta_type,
            }
        ),
        "episodes": datasets.Features(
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
        ),
        "ground_photos": datasets.Features(
            {"path": datasets.Value("string"), "image": datasets.Image()}
        ),
    }
    path = str(m.path)
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".agl-export-", dir=target.parent) as tmp:
        cache = str(Path(tmp) / "cache")

        def make(config: str, split: str, gen: Any, kwargs: dict[str, Any]) -> Any:
            ds = datasets.Dataset.from_generator(
                gen,
                features=features[config],
                cache_dir=cache,
                gen_kwargs=kwargs,
                writer_batch_size=ROWS_PER_WRITE,
                split=datasets.NamedSplit(export_split(split)),
            )
            info = ds.info
            info.description = _description(m, config)
            info.citation = meta.citation
            info.homepage = meta.homepage
            info.license = f"{meta.licence_id}: {meta.licence}"
            info.version = datasets.Version(f"{m.version}.0.0")
            info.config_name = config
            info.dataset_name = m.id
            return ds

        tables: dict[str, dict[str, Any]] = {"areas": {}, "episodes": {}, "ground_photos": {}}
        grounds: dict[str, set[str]] = {}
        for split in splits:
            kwargs = {
                "path": path,
                "split": split,
                "patches": patches,
                "meta_json": meta_note is not None,
            }
            tables["areas"][split] = make("areas", split, _area_rows, kwargs)
            if m.splits[split].episodes:
                tables["episodes"][split] = make(
                    "episodes", split, _episode_rows, {"path": path, "split": split}
                )
                found = {e.ground for e in m.episodes(split) if e.ground}
                if found:
                    grounds[split] = found
        for split, relpaths in grounds.items():
            tables["ground_photos"][split] = make(
                "ground_photos",
                split,
                _ground_rows,
                {"path": path, "relpaths": sorted(relpaths)},
            )
        staged = Path(tmp) / "out"
        staged.mkdir()
        written: dict[str, Any] = {}
        for config, parts in tables.items():
            if parts:
                dd = datasets.DatasetDict({export_split(s): ds for s, ds in parts.items()})
                dd.save_to_disk(str(staged / config))
                written[config] = dd
        shutil.copyfile(m.path / MANIFEST_FILE, staged / "agl_manifest.json")
        card = dataset_card(m, meta, written, meta_note, patches)
        (staged / CARD_FILE).write_text(card, encoding="utf-8")
        marker = {"agl_bench_export": 1, "manifest_id": m.id, "manifest_sha256": m.sha256}
        (staged / EXPORT_MARKER).write_text(json.dumps(marker) + "\n", encoding="utf-8")
        check_export_target(target, m, overwrite)  # again: the folder may have changed meanwhile
        if target.exists():  # the old export moves aside first: a crash leaves one of the two
            old = Path(tmp) / "previous"
            target.rename(old)
        staged.rename(target)
    return {config: datasets.load_from_disk(str(target / config)) for config in written}


def check_export_target(target: Path, m: Manifest, overwrite: bool) -> None:
    """Refuse an export folder that would lose data: a link, a file, the working directory or
    a folder holding it, the manifest's folder, a folder inside it or holding it, and (with
    ``overwrite``) any non-empty folder that an earlier export did not write (no
    :data:`EXPORT_MARKER`); without ``overwrite``, any non-empty folder."""
    if target.is_symlink():
        raise AglError(f"--to {target} is a symbolic link; give the folder itself")
    real = target.resolve()
    here = Path.cwd().resolve()
    home = Path(m.path).resolve()
    if real == here or real in here.parents:
        raise AglError(
            f"--to {target} is the working directory (or holds it); export into a new folder "
            f"such as --to {target / 'export'}"
        )
    if real == home or real in home.parents or home in real.parents:
        raise AglError(
            f"--to {target} is the manifest's folder {home}, lies in it or holds it; export "
            f"anywhere outside it"
        )
    if not target.exists():
        return
    if not target.is_dir():
        raise AglError(f"--to {target} is a file; give a folder for the export")
    if not any(target.iterdir()):
        return
    if not overwrite:
        raise AglError(f"--to {target} exists and is not empty; pass --overwrite or another folder")
    if not (target / EXPORT_MARKER).is_file():
        raise AglError(
            f"--to {target} holds files that an agl-bench export did not write (no "
            f"{EXPORT_MARKER}); --overwrite replaces only an earlier export: give a new or empty "
            f"folder"
        )


def _description(m: Manifest, config: str) -> str:
    what = {
        "areas": "search areas (whole images, per-cell patches, cell texts, facts)",
        "episodes": "fixed evaluation episodes (start, goal, distance, window, goals)",
        "ground_photos": "ground-level goal photos",
    }[config]
    return (
        f"agl-bench manifest {m.id} (sha256 {m.sha256}), dataset {m.dataset} version "
        f"{m.version}: {what}"
    )


# -- the dataset card ------------------------------------------------------------------------------
def dataset_card(
    m: Manifest,
    meta: DatasetMeta,
    tables: Mapping[str, Any],
    meta_note: str | None,
    patches: bool,
) -> str:
    """The README.md of the export: Hub metadata (licence, configs, features, splits) in YAML,
    then the licence in words, the citation, the version, the builder's parameters and the
    manifest's sha256."""
    from datasets.info import DatasetInfosDict
    from huggingface_hub import DatasetCard, DatasetCardData

    configs = []
    for config, dd in tables.items():
        files = [{"split": s, "path": f"{config}/{s}/*.arrow"} for s in dd]
        configs.append({"config_name": config, "data_files": files})
    extra: dict[str, Any] = {}
    if meta.licence_id == "other":
        extra["license_name"] = f"{m.dataset}-terms"
        extra["license_details"] = meta.licence
    card_data = DatasetCardData(
        pretty_name=f"agl-bench {m.id}",
        license=meta.licence_id,
        tags=["active-geo-localization", "remote-sensing", "agl-bench"],
        configs=configs,
        **extra,
    )
    infos = DatasetInfosDict({c: next(iter(dd.values())).info for c, dd in tables.items()})
    for config, dd in tables.items():  # every split of the config, not only the first's
        info = infos[config]
        info.splits = datasets_splits(dd)
    infos.to_dataset_card_data(card_data)
    builder = m.doc.get("builder") or {}
    protocol = m.doc.get("protocol") or {}
    rows = "\n".join(
        f"| `{config}` | `{split}` | {part.num_rows} |"
        for config, dd in tables.items()
        for split, part in dd.items()
    )
    cite = meta.citation or "(the builder states no citation)"
    patch_note = "`areas.patches` holds the observed cells in row-major order"
    patch_note += (
        "." if patches else " where the dataset stores them as files (cut cells left out)."
    )
    meta_text = (
        f"`areas.meta` is JSON text: {meta_note}."
        if meta_note
        else "`areas.meta` holds the area's facts as nested features."
    )
    body = f"""
# agl-bench manifest `{m.id}`

Search areas and fixed evaluation episodes of the agl-bench manifest `{m.id}` (dataset
`{m.dataset}`), exported by agl-bench {__version__}. The task is active geo-localization: an
agent moves over a grid of aerial patches, sees only the patch under it, and must reach a goal
cell given as an aerial patch, a ground photo or a text within a step budget.

| | |
|---|---|
| manifest id | `{m.id}` |
| manifest sha256 | `{m.sha256}` |
| version | {m.version} (the manifest's; `datasets` version {m.version}.0.0) |
| dataset | `{m.dataset}` |
| grid | {m.grid.rows} x {m.grid.cols} |
| track | {m.track.label()} |
| distances | {", ".join(str(d) for d in m.distances)} |
| episodes per area and distance (K) | {protocol.get("k", "-")} |
| protocol seed | {protocol.get("seed", "-")} |
| goal modalities | {", ".join(m.modalities)} |
| builder | `{builder.get("name", "-")}` (agl-bench {builder.get("agl_bench", "-")}) |
| licence | {meta.licence_id} |
| homepage | {meta.homepage or "-"} |

## Licence

{meta.licence}.

## Citation

```bibtex
{cite}
```

## Builder parameters

```json
{json.dumps(builder.get("params") or {}, indent=2, sort_keys=True)}
```

## Configs and splits

| config | split | rows |
|---|---|---:|
{rows}

The manifest's `val` split is `validation` here. {patch_note} {meta_text}
`agl_manifest.json` is the manifest's `manifest.json`: the sha256 of every file it holds and
of the source files it was built from.

```python
import datasets

areas = datasets.load_from_disk("EXPORT/areas")  # or load_dataset("EXPORT", "areas")
episodes = datasets.load_dataset("EXPORT", "episodes")
episodes["test"][0]["goal"], areas["test"][0]["patches"][0]
```
"""
    return str(DatasetCard(f"---\n{card_data.to_yaml()}\n---\n{body}"))


def datasets_splits(dd: Any) -> Any:
    """The ``SplitDict`` of every split of a DatasetDict (names and row counts)."""
    import datasets

    splits = datasets.SplitDict()
    for name, part in dd.items():
        splits.add(datasets.SplitInfo(name=name, num_examples=part.num_rows))
    return splits


def push_to_hub(local: str | Path, repo_id: str, private: bool = False) -> str:
    """Upload an export folder (card, configs, manifest) to a hub dataset repository as it is;
    a clear error when offline or refused."""
    require("datasets", HF_INSTALL, "pushing to the Hugging Face hub")
    from huggingface_hub import HfApi

    folder = Path(local).expanduser()
    if not (folder / CARD_FILE).exists():
        raise AglError(f"{folder} is not an agl-bench export (no {CARD_FILE}); run export first")
    try:
        api = HfApi()
        api.create_repo(repo_id, repo_type="dataset", private=private, exist_ok=True)
        api.upload_folder(
            repo_id=repo_id,
            folder_path=str(folder),
            repo_type="dataset",
            ignore_patterns=[EXPORT_MARKER],  # local bookkeeping, not part of the dataset
        )
    except Exception as exc:  # offline, no token, refused: the hub has many error types
        raise AglError(
            f"cannot push to the hub repository {repo_id!r} ({type(exc).__name__}: {exc}); check "
            f"the network, HF_HUB_OFFLINE, and `hf auth login`. The export itself is in {folder}"
        ) from None
    return f"https://huggingface.co/datasets/{repo_id}"
