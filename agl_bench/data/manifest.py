"""Versioned episode manifests (schema v1): write once, read many, verify any time.

A manifest is a folder::

    <dataset>-<rows>x<cols>-v<version>/
        manifest.json            # keys below; "files" lists the sha256 of every other file
        areas/<split>.jsonl      # one Area record per line
        episodes/<split>.jsonl   # one Episode record per line (evaluation splits)
        images/...               # area images (or per-cell patches) written by the builder

``manifest.json`` holds ``schema_version``, ``dataset``, ``version``, ``id``, ``grid``,
``protocol`` (seed, K, distances; ``track`` {name, version} for every track but the paper track,
whose manifests keep the bytes they had before tracks existed), ``modalities``, ``splits``,
``builder`` (name and parameters), ``sources`` (checksums of the source files), ``files`` (sha256
per file) and ``sha256``: the hash of the canonical JSON of everything else, so it changes
whenever anything that can change a result (source checksums, cell geometry, episodes, pixels)
changes.

Builds are deterministic and atomic: the writer fills a temporary sibling folder, then renames it.
A version that exists with other content is never overwritten.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from agl_bench.core.errors import (
    ManifestError,
    ManifestExistsError,
    NotFoundError,
    ProtocolError,
    unknown,
)
from agl_bench.core.limits import MAX_AREA_CELLS, MAX_CELL_PX, MAX_GRID, MAX_JSON_DEPTH, json_depth
from agl_bench.core.protocol import Grid
from agl_bench.core.specs import SPLITS, Area, Episode
from agl_bench.core.tracks import PAPER, Track, track_from
from agl_bench.data.io import (
    atomic_write_bytes,
    canonical_json,
    read_json,
    sha256_bytes,
    sha256_file,
)

MANIFEST_SCHEMA_VERSION = 1
MANIFEST_FILE = "manifest.json"
REQUIRED_KEYS = ("schema_version", "dataset", "version", "grid", "splits", "sha256")

#: ``[namespace/]name[-vN]``, the gymnasium / Minari ID grammar.
ID_RE = re.compile(r"^(?:(?P<namespace>[\w.-]+)/)?(?P<name>[\w.-]+?)(?:-v(?P<version>\d+))?$")


def manifest_id(dataset: str, grid: Grid, version: int, track: str | None = None) -> str:
    """``<dataset>-<rows>x<cols>-v<version>``, the folder name of a manifest; for a track other
    than the paper's, ``<dataset>-<track>-<rows>x<cols>-v<version>`` (``synthetic-search-8x8-v3``).
    """
    if track is None or track == PAPER.name:
        return f"{dataset}-{grid.label()}-v{version}"
    return f"{dataset}-{track}-{grid.label()}-v{version}"


def parse_id(text: str) -> tuple[str | None, str, int | None]:
    """Split an ID into ``(namespace, name, version)``; the exact inverse of :func:`manifest_id`."""
    match = ID_RE.match(text)
    if not match:
        raise ManifestError(
            f"{text!r} is not a manifest id; ids look like synthetic-5x5-v3 (name-vN)"
        )
    version = match.group("version")
    return match.group("namespace"), match.group("name"), int(version) if version else None


def _content_hash(doc: dict[str, Any]) -> str:
    return sha256_bytes(canonical_json({k: v for k, v in doc.items() if k != "sha256"}).encode())


@dataclass(frozen=True)
class SplitInfo:
    areas: str
    episodes: str | None
    n_areas: int
    n_episodes: int


@dataclass(frozen=True)
class Manifest:
    """A loaded manifest. Use :func:`load_manifest` to make one."""

    path: Path
    doc: dict[str, Any] = field(repr=False)
    #: Follow links when checking the paths of records (``verify``); files are always checked
    #: with links followed when read (:meth:`file`).
    resolve_paths: bool = field(default=False, repr=False, compare=False)

    # -- header ------------------------------------------------------------------------------------
    @property
    def id(self) -> str:
        return str(self.doc.get("id", self.path.name))

    @property
    def dataset(self) -> str:
        return str(self.doc["dataset"])

    @property
    def version(self) -> int:
        return int(self.doc["version"])

    @property
    def sha256(self) -> str:
        return str(self.doc["sha256"])

    @property
    def grid(self) -> Grid:
        g = self.doc["grid"]
        return Grid(int(g["rows"]), int(g["cols"]))

    @property
    def distances(self) -> tuple[int, ...]:
        return tuple(int(d) for d in self.doc["protocol"]["distances"])

    @property
    def track(self) -> Track:
        """The manifest's track (``protocol.track``; a manifest without one is the paper's)."""
        return track_from(self.doc.get("protocol"))

    @property
    def design(self) -> str:
        """How the evaluation episodes were drawn: ``independent`` (each area on its own) or
        ``balanced`` (:func:`~agl_bench.data.episodes.draw_balanced_split`)."""
        return str(self.doc.get("protocol", {}).get("design", "independent"))

    @property
    def modalities(self) -> tuple[str, ...]:
        return tuple(self.doc.get("modalities", ("aerial",)))

    @property
    def splits(self) -> dict[str, SplitInfo]:
        return {name: SplitInfo(**info) for name, info in self.doc["splits"].items()}

    def check_split(self, split: str) -> SplitInfo:
        splits = self.splits
        if split in SPLITS and split not in splits:  # a split its build left empty
            held = ", ".join(f"{name} {info.n_areas} areas" for name, info in splits.items())
            raise ManifestError(
                f"manifest {self.id} has no {split} split (it holds {held or 'none'}): its "
                f"build put no scene there (see builder.warnings in its manifest.json); rebuild "
                f"it from more scenes, or with another split policy (--split-policy official)"
            )
        if split not in splits:
            raise unknown("split", split, splits)
        return splits[split]

    # -- records -----------------------------------------------------------------------------------
    def areas(self, split: str) -> dict[str, Area]:
        """The split's areas by id, in file order."""
        return self._areas(split)

    def episodes(self, split: str) -> list[Episode]:
        """The split's fixed evaluation episodes, in file order."""
        return list(self._episodes(split))

    def run_distances(self, distances: Sequence[int] | None = None) -> tuple[int, ...]:
        """A run's distance set: ``distances`` checked against the grid and against the
        distances this manifest holds episodes at (default: all of them)."""
        available = self.distances
        wanted = tuple(int(d) for d in distances) if distances is not None else available
        for d in wanted:
            self.grid.check_distance(d)
        missing = sorted(set(wanted) - set(available))
        if missing:
            raise ProtocolError(
                f"manifest {self.id} holds no episodes at C={missing}; its distance set is "
                f"{list(available)} (build a manifest with other distances, or pass --distances "
                f"{available[0]}-{available[-1]})"
            )
        return wanted

    def select(
        self, split: str, distances: Sequence[int] | None = None
    ) -> tuple[list[Episode], tuple[int, ...]]:
        """The split's fixed episodes at ``distances`` (checked by :meth:`run_distances`), in
        file order, and the distance set."""
        wanted = self.run_distances(distances)
        keep = set(wanted)
        return [e for e in self._episodes(split) if e.distance in keep], wanted

    def with_episodes(self, split: str, episodes: Iterable[Episode]) -> Manifest:
        """This manifest with ``episodes`` in place of ``split``'s fixed ones (the evaluated
        tier's private episodes): the same areas, files and hash; nothing is written."""
        self.check_split(split)
        other = Manifest(self.path, self.doc, self.resolve_paths)
        other._episode_cache[split] = tuple(episodes)
        return other

    def all_areas(self) -> dict[str, Area]:
        out: dict[str, Area] = {}
        for split in self.splits:
            out.update(self._areas(split))
        return out

    def episode(self, split: str, episode_id: str) -> Episode:
        for ep in self._episodes(split):
            if ep.episode_id == episode_id:
                return ep
        raise NotFoundError(
            f"episode {episode_id!r} is not in split {split!r} of manifest {self.id}; "
            f"ids look like {self._episodes(split)[0].episode_id if self._episodes(split) else '-'}"
        )

    def file(self, relpath: str) -> Path:
        """Path of a file listed in the manifest, confined to its folder.

        Raises:
            ManifestError: ``relpath`` is not a plain relative path inside the folder (absolute,
                ``..``, a backslash, a link leading out) or is not in the ``files`` table.
        """
        path = confined(self.path, relpath, f"manifest {self.path / MANIFEST_FILE}")
        files = self.doc.get("files")
        if isinstance(files, dict) and relpath not in files:
            raise ManifestError(
                f"manifest {self.path / MANIFEST_FILE} names {relpath!r}, which its files table "
                f"does not list (so no sha256 guards it); rebuild it with `agl-bench build`"
            )
        return path

    def expected_sha256(self, relpath: str) -> str | None:
        return self.doc.get("files", {}).get(relpath)

    @cached_property
    def _area_cache(self) -> dict[str, dict[str, Area]]:
        return {}

    @cached_property
    def _episode_cache(self) -> dict[str, tuple[Episode, ...]]:
        return {}

    def _areas(self, split: str) -> dict[str, Area]:
        if split not in self._area_cache:
            info = self.check_split(split)
            records = [
                Area.from_json(_checked_area(r, self, info.areas, n))
                for n, r in enumerate(self._read_jsonl(info.areas), 1)
            ]
            self._area_cache[split] = {a.area_id: a for a in records}
        return self._area_cache[split]

    def _episodes(self, split: str) -> tuple[Episode, ...]:
        if split not in self._episode_cache:
            info = self.check_split(split)
            if info.episodes is None:
                raise ManifestError(
                    f"split {split!r} of manifest {self.id} has no fixed episodes (training "
                    f"splits draw tasks at run time); evaluate on one of: "
                    f"{', '.join(s for s, i in self.splits.items() if i.episodes)}"
                )
            self._episode_cache[split] = tuple(
                Episode.from_json(_checked_episode(r, self, info.episodes, n))
                for n, r in enumerate(self._read_jsonl(info.episodes), 1)
            )
        return self._episode_cache[split]

    def _read_jsonl(self, relpath: str) -> Iterator[dict[str, Any]]:
        from agl_bench.data.io import check_regular_file

        path = self.file(relpath)
        check_regular_file(path, "manifest record file", ManifestError)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise ManifestError(
                f"manifest {self.path} lists {relpath} but the file is missing; rebuild it with "
                f"`agl-bench build`"
            ) from None
        expected = self.expected_sha256(relpath)
        if expected is not None and sha256_bytes(data) != expected:
            raise ManifestError(
                f"{path} does not match the sha256 in {self.path / MANIFEST_FILE}: the manifest "
                f"was modified after it was built; rebuild it with `agl-bench build`"
            )
        for number, line in enumerate(data.decode("utf-8").splitlines(), 1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except (json.JSONDecodeError, RecursionError) as exc:
                raise ManifestError(f"{path}:{number} is not valid JSON ({exc})") from None
            if not isinstance(record, dict) or json_depth(record) > MAX_JSON_DEPTH:
                raise ManifestError(
                    f"{path}:{number} must be one JSON object nested at most {MAX_JSON_DEPTH} "
                    f"deep; rebuild the manifest with `agl-bench build`"
                )
            yield record


def load_manifest(path: str | os.PathLike[str]) -> Manifest:
    """Load and check a manifest folder (or its ``manifest.json``).

    Checks the schema version, the required keys and the top-level hash; record files are
    checked against their hashes when first read. :func:`verify_manifest` checks every file.
    """
    p = Path(path)
    if p.name == MANIFEST_FILE:
        p = p.parent
    if not p.exists():
        raise ManifestError(
            f"no manifest at {p}; build one with `agl-bench build` (or pass --manifest PATH)"
        )
    doc = _read_doc(p)
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise ManifestError(f"{p / MANIFEST_FILE} lacks the keys {missing}; rebuild it")
    if doc["schema_version"] != MANIFEST_SCHEMA_VERSION:
        raise ManifestError(
            f"{p / MANIFEST_FILE} has schema_version={doc['schema_version']!r}; this agl-bench "
            f"reads version {MANIFEST_SCHEMA_VERSION}; rebuild it with this version"
        )
    if _content_hash(doc) != doc["sha256"]:
        raise ManifestError(
            f"{p / MANIFEST_FILE} does not match its own sha256: it was edited after the build; "
            f"rebuild it with `agl-bench build` or run `agl-bench verify {p}`"
        )
    problems = _doc_problems(p, doc)
    if problems:
        raise ManifestError(
            f"{p / MANIFEST_FILE}: {problems[0]}; rebuild it with `agl-bench build`"
        )
    return Manifest(path=p, doc=doc)


def _read_doc(p: Path) -> dict[str, Any]:
    doc = read_json(p / MANIFEST_FILE, "manifest", ManifestError)  # too deep to parse: a message
    if not isinstance(doc, dict) or json_depth(doc) > MAX_JSON_DEPTH:
        raise ManifestError(
            f"{p / MANIFEST_FILE} must hold one JSON object nested at most {MAX_JSON_DEPTH} "
            f"deep; rebuild it with `agl-bench build`"
        )
    return doc


def path_problem(root: Path, relpath: Any, resolve: bool = True) -> str | None:
    """Why ``relpath`` is not a plain relative path inside ``root``, or None.

    Refused: a non-string or empty path, an absolute path, a ``..`` or ``.`` part, a backslash
    or NUL, and (``resolve``) a path whose resolved location (links followed) is outside
    ``root``. Without ``resolve`` only the text is checked (no file system access).
    """
    if not isinstance(relpath, str) or not relpath:
        return f"path {relpath!r} is not a non-empty string"
    parts = relpath.split("/")
    if relpath.startswith("/") or re.match(r"[A-Za-z]:", relpath):
        return f"path {relpath!r} is absolute; a manifest names files relative to its folder"
    if any(part in ("", ".", "..") for part in parts) or "\\" in relpath or "\x00" in relpath:
        return (
            f"path {relpath!r} has a '..', '.', empty or backslash part (it could lead outside "
            f"the manifest folder)"
        )
    if not resolve:
        return None
    base = root.resolve()
    resolved = (root / relpath).resolve()
    if base not in resolved.parents:
        return f"path {relpath!r} resolves to {resolved}, outside the manifest folder (a link?)"
    return None


def confined(root: Path, relpath: Any, where: str, resolve: bool = True) -> Path:
    """``root / relpath`` when :func:`path_problem` finds nothing, else :class:`ManifestError`."""
    problem = path_problem(root, relpath, resolve)
    if problem is not None:
        raise ManifestError(
            f"{where}: {problem}; every file of a manifest must lie inside its folder: rebuild "
            f"it with `agl-bench build`"
        )
    return root / relpath


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _int_pair(value: Any, low: int, high: int) -> bool:
    return (
        isinstance(value, list | tuple)
        and len(value) == 2
        and all(_is_int(v) and low <= v <= high for v in value)
    )


def _link_problems(p: Path, relpaths: Iterable[str]) -> list[str]:
    """Listed files that lead outside ``p`` through a link (of a folder or of the file itself).

    Each folder is resolved once and each file only ``lstat``-ed, so a manifest of thousands of
    files is checked in milliseconds on every load.
    """
    base = p.resolve()
    root = str(p)
    folders: dict[str, bool] = {"": False}  # folder -> it leads outside
    problems: list[str] = []
    for relpath in relpaths:
        parent = relpath.rpartition("/")[0]
        if parent not in folders:
            folders[parent] = not _inside(base, (p / parent).resolve())
        outside = folders[parent]
        if not outside:
            try:
                is_link = stat.S_ISLNK(os.lstat(os.path.join(root, relpath)).st_mode)
            except OSError:
                continue  # missing: verify reports it, a read names it
            if not is_link:
                continue
            outside = not _inside(base, (p / relpath).resolve(), strict=True)
        if outside:
            problems.append(
                f"files table: path {relpath!r} resolves to {(p / relpath).resolve()}, outside "
                f"the manifest folder (a link?)"
            )
    return problems


def _inside(base: Path, resolved: Path, strict: bool = False) -> bool:
    """``resolved`` is ``base`` (unless ``strict``) or below it."""
    return (resolved == base and not strict) or base in resolved.parents


def _doc_problems(p: Path, doc: dict[str, Any], resolve: bool = False) -> list[str]:
    """Structure, bounds and paths of a ``manifest.json`` (not its hashes): every path plain and
    relative, and no listed file reached through a link leading out (``resolve`` resolves each
    path in full instead, for ``verify``)."""
    problems: list[str] = []
    grid = doc.get("grid")
    if not (
        isinstance(grid, dict)
        and all(_is_int(grid.get(k)) and 2 <= grid[k] <= MAX_GRID for k in ("rows", "cols"))
    ):
        problems.append(
            f"grid {str(grid)[:80]} must be {{'rows', 'cols'}}, whole numbers 2..{MAX_GRID}"
        )
    files = doc.get("files", {})
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        problems.append("files must map relative paths to sha256 strings")
        files = {}
    plain = []
    for relpath in sorted(files):
        problem = path_problem(p, relpath, resolve)
        if problem:
            problems.append(f"files table: {problem}")
        else:
            plain.append(relpath)
    if not resolve:
        problems.extend(_link_problems(p, plain))
    splits = doc.get("splits")
    if not isinstance(splits, dict):
        return [*problems, "splits must be a JSON object"]
    for name, info in splits.items():
        if (
            not isinstance(info, dict)
            or set(info) != {"areas", "episodes", "n_areas", "n_episodes"}
            or not _is_int(info["n_areas"])
            or not _is_int(info["n_episodes"])
        ):
            problems.append(f"split {name!r} must hold areas, episodes, n_areas, n_episodes")
            continue
        for key in ("areas", "episodes"):
            if key == "episodes" and info[key] is None:
                continue
            problem = path_problem(p, info[key], resolve)
            if problem:
                problems.append(f"split {name!r} {key}: {problem}")
            elif files and info[key] not in files:
                problems.append(f"split {name!r} {key}: {info[key]!r} is not in the files table")
    protocol = doc.get("protocol", {})
    distances = protocol.get("distances", []) if isinstance(protocol, dict) else None
    if not isinstance(distances, list) or not all(
        _is_int(d) and 1 <= d <= 2 * MAX_GRID - 2 for d in distances
    ):
        problems.append(f"protocol.distances {str(distances)[:80]} must be whole numbers")
    return problems


def _record_paths(record: dict[str, Any], keys: tuple[str, ...]) -> list[Any]:
    out: list[Any] = []
    for key in keys:
        value = record.get(key)
        if value is None:
            continue
        out.extend(value if key == "patches" and isinstance(value, list) else [value])
    return out


def _check_paths(record: dict[str, Any], keys: tuple[str, ...], m: Manifest, where: str) -> None:
    """Paths of a record: plain, relative and listed (links are followed when a file is read,
    in :meth:`Manifest.file`, and by ``verify``)."""
    files = m.doc.get("files")
    for relpath in _record_paths(record, keys):
        confined(m.path, relpath, where, resolve=m.resolve_paths)
        if isinstance(files, dict) and relpath not in files:
            raise ManifestError(
                f"{where} names {relpath!r}, which the files table of {m.path / MANIFEST_FILE} "
                f"does not list (so no sha256 guards it); rebuild it with `agl-bench build`"
            )


def _checked_area(record: dict[str, Any], m: Manifest, relpath: str, line: int) -> dict[str, Any]:
    """An area record with whole-number, bounded geometry and paths inside the manifest."""
    where = f"{m.path / relpath}:{line}"
    for key, low, high in (
        ("cells", 1, MAX_AREA_CELLS),
        ("cell_px", 1, MAX_CELL_PX),
        ("origin", 0, MAX_AREA_CELLS * MAX_CELL_PX),
    ):
        if key in record and not _int_pair(record[key], low, high):
            raise ManifestError(
                f"{where}: area {key} {str(record[key])[:40]} must be two whole numbers "
                f"{low}..{high}; rebuild the manifest with `agl-bench build`"
            )
    _check_paths(record, ("image", "goal_image", "patches"), m, where)
    return record


def _checked_episode(
    record: dict[str, Any], m: Manifest, relpath: str, line: int
) -> dict[str, Any]:
    """An episode record with whole-number cells (no silent truncation of ``2.7``)."""
    where = f"{m.path / relpath}:{line}"
    for key in ("start", "goal", "window"):
        if key in record and not _int_pair(record[key], 0, MAX_AREA_CELLS):
            raise ManifestError(
                f"{where}: episode {key} {str(record[key])[:40]} must be two whole numbers "
                f"0..{MAX_AREA_CELLS}; rebuild the manifest with `agl-bench build`"
            )
    if "distance" in record and not _is_int(record["distance"]):
        raise ManifestError(f"{where}: episode distance {record['distance']!r} is not whole")
    _check_paths(record, ("ground",), m, where)
    return record


@dataclass(frozen=True)
class VerifyReport:
    path: Path
    sha256: str
    n_files: int
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


def verify_manifest(path: str | os.PathLike[str]) -> VerifyReport:
    """Recompute every hash; the report names the first file that differs first."""
    p = Path(path)
    if p.name == MANIFEST_FILE:
        p = p.parent
    doc = _read_doc(p)
    if "files" not in doc or "sha256" not in doc:
        raise ManifestError(f"{p / MANIFEST_FILE} is not an agl-bench manifest (no files/sha256)")
    problems = _doc_problems(p, doc, resolve=True)
    structure_ok = not problems
    if not isinstance(doc["files"], dict):
        return VerifyReport(p, str(doc["sha256"]), 0, tuple(problems))
    for relpath, expected in sorted(doc["files"].items()):
        file = p / relpath
        if path_problem(p, relpath) is not None:
            continue  # reported above; never read
        if file.is_symlink():
            problems.append(f"{relpath}: a symbolic link (a manifest holds plain files)")
        elif not file.is_file():
            problems.append(f"{relpath}: missing")
        elif sha256_file(file) != expected:
            problems.append(f"{relpath}: sha256 differs from the manifest")
    listed = set(doc["files"]) | {MANIFEST_FILE}
    for file in sorted(p.rglob("*")):
        rel = file.relative_to(p).as_posix()
        if file.is_file() and rel not in listed:
            problems.append(f"{rel}: not listed in the manifest")
    if _content_hash(doc) != doc["sha256"]:
        problems.append(f"{MANIFEST_FILE}: content does not match its sha256")
    if structure_ok:
        problems.extend(_record_problems(p, doc))
    return VerifyReport(p, str(doc["sha256"]), len(doc["files"]), tuple(problems))


def _record_problems(p: Path, doc: dict[str, Any]) -> list[str]:
    """Paths and geometry of every area and episode record (a resealed record that names
    ``../outside.png`` has matching hashes, but must not verify)."""
    m = Manifest(path=p, doc=doc, resolve_paths=True)
    problems: list[str] = []
    for split in m.splits:
        try:
            m.areas(split)
            if m.splits[split].episodes:
                m.episodes(split)
        except ManifestError as exc:
            problems.append(f"split {split}: {exc}")
    return problems


def _jsonl(records: Iterable[dict[str, Any]]) -> bytes:
    return "".join(canonical_json(r) + "\n" for r in records).encode("utf-8")


class ManifestWriter:
    """Write a manifest atomically.

    Use as a context manager; files go to a temporary sibling folder and the folder is renamed
    into place by :meth:`finish`. Leaving the block with an exception removes the temporary folder.

    Args:
        root: Folder that will hold the manifest folder.
        dataset: Dataset name (``synthetic``, ``masa``...).
        version: Integer version; bump it whenever the content changes.
        grid: The agent's grid.
        distances: The protocol's distance set for this grid.
        k: Episodes per area and distance.
        seed: Protocol seed of the per-(area, C) streams.
        modalities: Goal modalities the manifest supports.
        builder: Builder name and parameters (recorded, and part of the hash).
        track: The track whose episodes the manifest holds (default the paper track). Any other
            track is written as ``protocol.track`` {name, version} and named in the id
            (:func:`manifest_id`); the paper track writes nothing, so paper manifests keep the
            content hash they had before tracks existed.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        dataset: str,
        version: int,
        grid: Grid,
        distances: Iterable[int],
        k: int,
        seed: int,
        modalities: Iterable[str],
        builder: dict[str, Any],
        track: Track = PAPER,
        design: str = "independent",
    ) -> None:
        if not re.fullmatch(r"[a-z][a-z0-9_.]*", dataset):
            raise ManifestError(f"dataset name {dataset!r} must be lower-case letters/digits")
        if int(version) < 1:
            raise ManifestError(f"manifest version must be >= 1, got version={version}")
        if not (2 <= grid.rows <= MAX_GRID and 2 <= grid.cols <= MAX_GRID):
            raise ManifestError(
                f"grid {grid.label()} is outside the allowed 2..{MAX_GRID} cells per side "
                f"(limits: docs/protocol.md)"
            )
        self.root = Path(root)
        self.grid = grid
        self.track = track
        self.id = manifest_id(dataset, grid, int(version), track.name)
        self.target = self.root / self.id
        self.doc: dict[str, Any] = {
            "schema_version": MANIFEST_SCHEMA_VERSION,
            "id": self.id,
            "dataset": dataset,
            "version": int(version),
            "grid": {"rows": grid.rows, "cols": grid.cols},
            "protocol": {
                "version": 1,
                "seed": int(seed),
                "k": int(k),
                "distances": [int(d) for d in distances],
            },
            "modalities": list(modalities),
            "builder": builder,
            "sources": {},
            "splits": {},
        }
        if track.name != PAPER.name:
            self.doc["protocol"]["track"] = track.ref()
        if design != "independent":  # older manifests keep their content hash
            from agl_bench.data.episodes import DESIGNS

            if design not in DESIGNS:
                raise unknown("episode design", design, DESIGNS)
            self.doc["protocol"]["design"] = design
        self._files: dict[str, str] = {}
        self._tmp: Path | None = None

    def __enter__(self) -> ManifestWriter:
        self.root.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.id}.", suffix=".partial", dir=self.root))
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._tmp is not None and self._tmp.exists():
            shutil.rmtree(self._tmp, ignore_errors=True)

    @property
    def tmp(self) -> Path:
        if self._tmp is None:
            raise RuntimeError("use ManifestWriter as a context manager")
        return self._tmp

    def add_file(self, relpath: str, data: bytes) -> str:
        """Store a file (image, patch) in the manifest; returns ``relpath``."""
        if relpath in self._files:
            raise ManifestError(f"two files of the manifest would both be named {relpath}")
        path = self.tmp / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        self._files[relpath] = sha256_bytes(data)
        return relpath

    def add_source(self, name: str, sha256: str) -> None:
        """Record the checksum of a source file the manifest was built from."""
        self.doc["sources"][name] = sha256

    def add_split(self, split: str, areas: list[Area], episodes: list[Episode] | None) -> None:
        """Write a split's area records and (for evaluation splits) its episodes."""
        if split not in SPLITS:
            raise unknown("split", split, SPLITS)
        ids = [a.area_id for a in areas]
        if len(set(ids)) != len(ids):
            raise ManifestError(f"split {split}: area ids repeat")
        areas_rel = self.add_file(f"areas/{split}.jsonl", _jsonl(a.to_json() for a in areas))
        episodes_rel = None
        if episodes is not None:
            episodes_rel = self.add_file(
                f"episodes/{split}.jsonl", _jsonl(e.to_json() for e in episodes)
            )
        self.doc["splits"][split] = {
            "areas": areas_rel,
            "episodes": episodes_rel,
            "n_areas": len(areas),
            "n_episodes": len(episodes) if episodes is not None else 0,
        }

    def finish(self) -> tuple[Path, bool]:
        """Seal and move into place. Returns ``(path, created)``; ``created`` is False when the
        same content existed already. Raises :class:`ManifestExistsError` for other content."""
        self._check_scenes()
        self.doc["files"] = dict(sorted(self._files.items()))
        self.doc["sha256"] = _content_hash(self.doc)
        text = json.dumps(self.doc, indent=2, sort_keys=True, ensure_ascii=False) + "\n"
        atomic_write_bytes(self.tmp / MANIFEST_FILE, text.encode("utf-8"))
        if self.target.exists():
            try:
                existing = load_manifest(self.target).sha256
            except ManifestError:
                existing = None
            if existing == self.doc["sha256"]:
                return self.target, False
            raise ManifestExistsError(
                f"{self.target} exists with other content (sha256 {existing or 'unreadable'}, "
                f"new {self.doc['sha256']}); versions are immutable: pass --version "
                f"{self.doc['version'] + 1} or remove the old folder"
            )
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp made it 0700: a folder gets what mkdir gives
        os.replace(self.tmp, self.target)
        self._tmp = None
        return self.target, True

    def _check_scenes(self) -> None:
        """A scene never feeds two splits."""
        seen: dict[str, str] = {}
        for split, info in self.doc["splits"].items():
            for line in (self.tmp / info["areas"]).read_text().splitlines():
                scene = json.loads(line)["scene"]
                if seen.setdefault(scene, split) != split:
                    raise ManifestError(
                        f"scene {scene!r} feeds both {seen[scene]} and {split}; splits are by scene"
                    )
