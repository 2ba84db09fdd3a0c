"""``agl-bench matrix`` and ``agl-bench sweep --out-dir``: many runs, one results file per cell.

A *matrix file* (TOML or JSON) names the axes; every combination is a cell::

    # matrix.toml
    agents = ["random", "blind", "gomaa"]
    manifests = ["synthetic-5x5-v3"]     # ids or folders (default: each track's synthetic world)
    tracks = ["paper"]                   # default: the manifests' tracks, or ["paper"]
    budgets = ["default", 12]            # "default": the track's budget for the grid
    seeds = [0, 1]                       # seed of trial 0 (default [0])
    split = "test"                       # optional: split, distances, modality, trials, mode, grid
    salt = "5eed"                        # optional: one run salt for every cell (default: each
                                         # cell draws a secret one; results record it)

Cells run as Ray tasks (``backend="ray"``) or one after another in this process (``local``);
either way each finished cell is written at once as ``OUT/<cell id>.json`` (a results file, the
one ``agl-bench run`` writes for that cell) and recorded in ``OUT/index.json``. A second run over
the same folder keeps every cell whose file is complete and valid (its agent, manifest hash,
protocol and seeds are the cell's, it holds every episode of every trial exactly once, each
record is a legal episode whose success and steps follow from its path, its metrics re-score
from its records, and its hash is the one the index recorded: a missing or broken index keeps
nothing) and runs the rest.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from agl_bench.core.errors import AglError
from agl_bench.data.manifest import Manifest
from agl_bench.distributed.cluster import (
    DEFAULT_RETRIES,
    applied_env,
    check_backend,
    connect,
    wait_all,
    worker_env,
)

INDEX = "index.json"
INDEX_FORMAT = "agl-bench-matrix"
INDEX_VERSION = 1
KEYS = (
    "agents",
    "manifests",
    "tracks",
    "budgets",
    "seeds",
    "split",
    "distances",
    "modality",
    "trials",
    "mode",
    "grid",
    "salt",
)


@dataclass(frozen=True)
class Cell:
    """One run of a matrix: an agent on a manifest's split under one budget and seed."""

    agent: str
    manifest_path: str
    manifest_id: str
    manifest_sha256: str
    track: str
    budget: int
    seed: int
    split: str = "test"
    distances: tuple[int, ...] | None = None
    modality: str = "aerial"
    trials: int | None = None
    mode: str = "auto"
    #: The run salt of every cell (None: each run draws a secret one); not part of the cell id.
    salt: str | None = None

    @property
    def id(self) -> str:
        """A file-name-safe name: agent, manifest, split, [C], B, seed (and what is not default)."""
        parts = [self.agent, self.manifest_id, self.split]
        if self.distances is not None:
            parts.append("C" + "-".join(str(c) for c in self.distances))
        parts += [f"B{self.budget}", f"seed{self.seed}"]
        if self.modality != "aerial":
            parts.append(self.modality)
        if self.trials is not None:
            parts.append(f"trials{self.trials}")
        if self.mode != "auto":
            parts.append(self.mode)
        return re.sub(r"[^A-Za-z0-9._-]+", "_", "__".join(parts))

    def describe(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["distances"] = list(self.distances) if self.distances is not None else None
        return doc


def _fail(where: str, message: str) -> AglError:
    return AglError(f"{where}: {message}")


def _list(raw: dict[str, Any], key: str, where: str, kind: type | tuple[type, ...]) -> list[Any]:
    value = raw.get(key)
    if not isinstance(value, list) or not value:
        raise _fail(where, f"{key!r} must be a non-empty list, got {value!r}")
    for v in value:
        if not isinstance(v, kind) or isinstance(v, bool):
            raise _fail(where, f"{key!r} holds {v!r}, which is not a {_kind_name(kind)}")
    return value


#: The most cells one matrix may plan (agents x manifests x budgets x seeds).
MAX_CELLS = 10_000


def _bounded(where: str, key: str, value: Any, bound: str) -> int:
    """``value`` as an int within the command line's bound for ``bound`` (a whole number,
    not a bool), else a message naming the key, the value and the allowed range."""
    from agl_bench.core.limits import CLI_BOUNDS

    low, high = CLI_BOUNDS[bound]
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise _fail(
            where,
            f"{key!r} holds {value!r}; it must be a whole number in {int(low)}..{int(high)} "
            f"(the same bound as the command line's --{bound.replace('_', '-')})",
        )
    return int(value)


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(
        {"str": "string", "int": "integer"}.get(k.__name__, k.__name__) for k in kinds
    )


def read_matrix_file(path: str | Path) -> dict[str, Any]:
    """The raw table of a ``.toml`` or ``.json`` matrix file."""
    from agl_bench.data.io import check_regular_file

    p = Path(path)
    check_regular_file(p, "matrix file")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise AglError(f"matrix file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise AglError(f"cannot read matrix file {p}: {exc}") from None
    if p.suffix.lower() == ".json":
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise AglError(f"matrix file {p} is not valid JSON ({exc})") from None
    elif p.suffix.lower() == ".toml":
        try:
            import tomllib
        except ImportError:  # Python 3.10
            raise AglError(f"{p}: TOML needs Python 3.11 or newer; write it as JSON") from None
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise AglError(f"matrix file {p} is not valid TOML ({exc})") from None
    else:
        raise AglError(f"matrix file {p} must end in .toml or .json")
    if not isinstance(raw, dict):
        raise AglError(f"matrix file {p} must hold a table (a JSON object)")
    unknown = sorted(set(raw) - set(KEYS))
    if unknown:
        raise AglError(f"{p}: unknown keys {unknown}; a matrix file takes {', '.join(KEYS)}")
    return raw


def load_matrix(path: str | Path, quiet: bool = True) -> list[Cell]:
    """The cells of a matrix file (manifests resolved, and built on first use, here)."""
    return matrix_cells(read_matrix_file(path), str(path), quiet=quiet)


def matrix_cells(raw: dict[str, Any], where: str = "matrix", quiet: bool = True) -> list[Cell]:
    """The cells of a matrix table (see the module docs); duplicates are dropped."""
    from agl_bench.core.protocol import Grid, check_budget, parse_distances
    from agl_bench.core.tracks import get_track
    from agl_bench.data.datasets import resolve_manifest

    agents = _list(raw, "agents", where, str)
    tracks = _list(raw, "tracks", where, str) if "tracks" in raw else None
    for t in tracks or ():
        get_track(t)
    grid = (
        Grid.square(_bounded(where, "grid", raw["grid"], "grid"))
        if raw.get("grid") is not None
        else None
    )
    budgets_raw = raw.get("budgets", ["default"])
    seeds_raw = raw.get("seeds", [0])
    sizes = [
        len(v) if isinstance(v, list) else 1
        for v in (agents, raw.get("manifests", tracks or ["paper"]), budgets_raw, seeds_raw)
    ]
    planned = sizes[0] * sizes[1] * sizes[2] * sizes[3]
    if planned > MAX_CELLS:
        raise _fail(
            where,
            f"the matrix plans {planned:,} cells (agents x manifests x budgets x seeds), more "
            f"than the {MAX_CELLS:,} one matrix may hold; split it into several files",
        )
    manifests: list[Manifest] = []
    if "manifests" in raw:
        for spec in _list(raw, "manifests", where, str):
            m = resolve_manifest(spec, grid, quiet=quiet)
            if tracks is not None and m.track.name not in tracks:
                raise _fail(
                    where,
                    f"manifest {m.id} holds {m.track.name}-track episodes, but 'tracks' lists "
                    f"only {tracks}; add {m.track.name!r} or drop the manifest",
                )
            manifests.append(m)
        for t in tracks or ():
            if not any(m.track.name == t for m in manifests):
                raise _fail(where, f"track {t!r} is listed, but no manifest in 'manifests' is one")
    else:
        manifests = [
            resolve_manifest(None, grid, quiet=quiet, track=get_track(t))
            for t in (tracks or ["paper"])
        ]
    budgets = _list(raw, "budgets", where, (int, str)) if "budgets" in raw else ["default"]
    for b in budgets:
        if isinstance(b, str) and b != "default":
            raise _fail(where, f"'budgets' holds {b!r}; use integers or \"default\"")
        if not isinstance(b, str):
            _bounded(where, "budgets", b, "budget")
    seeds = _list(raw, "seeds", where, int) if "seeds" in raw else [0]
    for seed in seeds:
        _bounded(where, "seeds", seed, "seed")
    split = str(raw.get("split", "test"))
    distances_raw = raw.get("distances")
    distances: tuple[int, ...] | None = None
    if distances_raw is not None:
        if isinstance(distances_raw, str):
            distances = tuple(parse_distances(distances_raw))
        elif isinstance(distances_raw, list) and all(isinstance(c, int) for c in distances_raw):
            distances = tuple(distances_raw)
        else:
            raise _fail(where, f"'distances' must be like \"4-8\" or [4, 5], got {distances_raw!r}")
    trials = raw.get("trials")
    if trials is not None:
        trials = _bounded(where, "trials", trials, "trials")
    for c in distances or ():
        _bounded(where, "distances", c, "distance")
    salt = raw.get("salt")
    if salt is not None:
        from agl_bench.run.spec import check_salt

        try:
            salt = check_salt(salt)
        except AglError as exc:
            raise _fail(where, f"'salt': {exc}") from None
    cells: dict[str, Cell] = {}
    for agent in agents:
        for m in manifests:
            m.check_split(split)
            for b in budgets:
                budget = m.track.budget_for(m.grid) if b == "default" else int(b)
                check_budget(budget)
                for seed in seeds:
                    cell = Cell(
                        agent=agent,
                        manifest_path=str(m.path),
                        manifest_id=m.id,
                        manifest_sha256=m.sha256,
                        track=m.track.name,
                        budget=budget,
                        seed=int(seed),
                        split=split,
                        distances=distances,
                        modality=str(raw.get("modality", "aerial")),
                        trials=trials,
                        mode=str(raw.get("mode", "auto")),
                        salt=salt,
                    )
                    cells.setdefault(cell.id, cell)
    return list(cells.values())


def sweep_cells(
    agent: str,
    manifest: Manifest,
    distance: int,
    budgets: Sequence[int],
    split: str = "test",
    modality: str = "aerial",
    trials: int | None = None,
    seed: int = 0,
    salt: str | None = None,
) -> list[Cell]:
    """The cells of ``agl-bench sweep``: one per budget, at the one distance ``distance``."""
    return [
        Cell(
            agent=agent,
            manifest_path=str(manifest.path),
            manifest_id=manifest.id,
            manifest_sha256=manifest.sha256,
            track=manifest.track.name,
            budget=int(b),
            seed=seed,
            split=split,
            distances=(distance,),
            modality=modality,
            trials=trials,
            salt=salt,
        )
        for b in budgets
    ]


# -- running a cell --------------------------------------------------------------------------------
def _load(cell: Cell) -> Manifest:
    from agl_bench.distributed.cluster import load_checked_manifest

    manifest: Manifest = load_checked_manifest(
        cell.manifest_path, cell.manifest_sha256, "the matrix's"
    )
    return manifest


def run_cell(cell: Cell, env: dict[str, str] | None = None) -> dict[str, Any]:
    """The results document of one cell (what ``agl-bench run`` writes for it); ``env``: the
    driver's ``AGL_BENCH_*`` variables, for a Ray worker (None: this process's own)."""
    from agl_bench.run.runner import run_agent

    with applied_env(env) if env is not None else nullcontext():
        return dict(
            run_agent(
                cell.agent,
                _load(cell),
                split=cell.split,
                budget=cell.budget,
                distances=cell.distances,
                modality=cell.modality,
                trials=cell.trials,
                seed=cell.seed,
                mode=cell.mode,
                salt=cell.salt,
            )
        )


def check_cell(doc: dict[str, Any], cell: Cell, manifest: Manifest) -> str | None:
    """None when ``doc`` is a complete, valid results file of ``cell``; else what is wrong."""
    from agl_bench.run.spec import select_episodes
    from agl_bench.score.results import rescore

    agent = doc.get("agent", {})
    dataset, protocol = doc.get("dataset", {}), doc.get("protocol", {})
    if agent.get("registry_name", agent.get("name")) != cell.agent:
        return f"agent {agent.get('name')!r}, not {cell.agent!r}"
    if dataset.get("manifest_sha256") != cell.manifest_sha256 or dataset.get("split") != cell.split:
        return "another manifest or split"
    episodes, wanted = select_episodes(manifest, cell.split, cell.distances)
    trials = protocol.get("trials")
    checks = {
        "budget": (protocol.get("budget"), cell.budget),
        "distances": (protocol.get("distances"), list(wanted)),
        "modality": (protocol.get("modality"), cell.modality),
        "seeds": (protocol.get("seeds"), [cell.seed + t for t in range(int(trials or 0))]),
    }
    if cell.trials is not None:
        checks["trials"] = (trials, cell.trials)
    if cell.mode != "auto":
        checks["evaluator"] = (protocol.get("evaluator"), cell.mode)
    if cell.salt is not None:
        checks["salt"] = (protocol.get("salt"), cell.salt)
    for key, (got, want) in checks.items():
        if got != want:
            return f"protocol.{key} is {got!r}, not {want!r}"
    records = doc.get("episodes", [])
    want_keys = {(e.episode_id, t) for e in episodes for t in range(int(trials or 0))}
    got_keys = [(r.get("episode_id"), r.get("trial")) for r in records]
    if len(got_keys) != len(want_keys) or set(got_keys) != want_keys:
        return f"{len(got_keys)} episode records, not the {len(want_keys)} of the cell"
    from agl_bench.core.errors import LeaderboardError
    from agl_bench.leaderboard.submit import check_trajectories

    by_id = {e.episode_id: e for e in episodes}
    for r in records:  # the manifest's start and goal, then the board's own trajectory check
        e = by_id[r["episode_id"]]
        if r.get("start") != list(e.start) or r.get("goal") != list(e.goal):
            return (
                f"episode {e.episode_id} trial {r.get('trial')}: not the manifest's start and goal"
            )
    try:
        check_trajectories(doc, "the cell's file")
    except LeaderboardError as exc:
        return str(exc)
    except (KeyError, TypeError, ValueError) as exc:
        return f"its records are malformed ({type(exc).__name__}: {exc})"
    try:
        if rescore(doc) != doc.get("metrics"):
            return "its metrics do not re-score from its records"
    except (AglError, KeyError, TypeError, ValueError) as exc:
        return f"its records do not score ({exc})"
    return None


def _index_path(out_dir: Path) -> Path:
    return out_dir / INDEX


def read_index(out_dir: str | Path) -> dict[str, dict[str, Any]]:
    """The cells ``OUT/index.json`` records, by id (empty when there is none or it is broken)."""
    path = _index_path(Path(out_dir))
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return {}
    if not isinstance(doc, dict) or doc.get("format") != INDEX_FORMAT:
        return {}
    cells = doc.get("cells")
    if not isinstance(cells, list):
        return {}
    return {str(c["id"]): c for c in cells if isinstance(c, dict) and "id" in c}


def _entry(cell: Cell, doc: dict[str, Any]) -> dict[str, Any]:
    from agl_bench.score.results import results_hash

    return {
        "id": cell.id,
        "file": f"{cell.id}.json",
        **cell.describe(),
        "sr": doc["metrics"].get("sr"),
        "episodes": len(doc["episodes"]),
        "results_sha256": results_hash(doc),
    }


def _write_index(out_dir: Path, entries: dict[str, dict[str, Any]], cells: list[Cell]) -> None:
    from agl_bench.data.io import atomic_write_json

    order = [c.id for c in cells]
    listed = [entries[i] for i in order if i in entries]
    listed += [e for i, e in sorted(entries.items()) if i not in set(order)]
    atomic_write_json(
        _index_path(out_dir),
        {"format": INDEX_FORMAT, "version": INDEX_VERSION, "cells": listed},
    )


@dataclass
class CellResult:
    cell: Cell
    doc: dict[str, Any]
    status: str  # "ran" or "kept"
    note: str | None = None  # why an existing file was not kept


def run_matrix(
    cells: Sequence[Cell],
    out_dir: str | Path | None = None,
    backend: str = "local",
    address: str | None = None,
    retries: int = DEFAULT_RETRIES,
    on_result: Callable[[CellResult], None] | None = None,
) -> list[CellResult]:
    """Run every cell not already done in ``out_dir``; results in the order of ``cells``.

    Args:
        cells: From :func:`load_matrix`, :func:`matrix_cells` or :func:`sweep_cells`.
        out_dir: Folder for ``<cell id>.json`` and ``index.json`` (None: write nothing, keep
            nothing).
        backend: ``local`` (one cell after another, here) or ``ray`` (one task per cell).
        address: Ray cluster address (default: join the local cluster or start one).
        retries: Re-runs of a cell whose Ray worker died.
        on_result: Called as each cell is kept or finished.
    """
    from agl_bench.core.errors import ResultsError
    from agl_bench.score.results import load_results, results_hash, write_results

    check_backend(backend)
    cells = list(cells)
    ids = [c.id for c in cells]
    if len(set(ids)) != len(ids):
        raise AglError("two cells have the same id; drop the duplicates")
    out = Path(out_dir) if out_dir is not None else None
    if out is not None and out.exists() and not out.is_dir():
        raise AglError(f"--out-dir {out} is a file; give a folder")
    index = read_index(out) if out is not None else {}
    results: dict[str, CellResult] = {}
    notes: dict[str, str] = {}
    manifests: dict[str, Manifest] = {}
    for cell in cells:
        if out is None or not (out / f"{cell.id}.json").exists():
            continue
        if cell.manifest_path not in manifests:
            manifests[cell.manifest_path] = _load(cell)
        try:
            doc = load_results(out / f"{cell.id}.json")
        except ResultsError as exc:
            notes[cell.id] = str(exc)
            continue
        problem = check_cell(doc, cell, manifests[cell.manifest_path])
        recorded = index.get(cell.id, {}).get("results_sha256")
        if problem is None and recorded is None:  # a missing or broken index vouches for nothing
            problem = "index.json does not record it (missing, broken or from another run)"
        if problem is None and recorded != results_hash(doc):
            problem = "its hash is not the one index.json recorded"
        if problem is not None:
            notes[cell.id] = problem
            continue
        results[cell.id] = CellResult(cell, doc, "kept")
        index[cell.id] = _entry(cell, doc)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        _write_index(out, index, cells)
    for r in results.values():
        if on_result is not None:
            on_result(r)
    todo = [c for c in cells if c.id not in results]

    def finished(cell: Cell, doc: dict[str, Any]) -> None:
        if out is not None:
            write_results(out / f"{cell.id}.json", doc)
            index[cell.id] = _entry(cell, doc)
            _write_index(out, index, cells)
        results[cell.id] = CellResult(cell, doc, "ran", notes.get(cell.id))
        if on_result is not None:
            on_result(results[cell.id])

    if backend == "local":
        for cell in todo:
            finished(cell, run_cell(cell))
    elif todo:
        ray = connect(address)
        task = ray.remote(num_cpus=1, max_retries=retries)(run_cell)
        env = worker_env()
        refs = [task.remote(cell, env) for cell in todo]
        wait_all(ray, refs, lambda i, doc: finished(todo[i], doc))
    return [results[c.id] for c in cells]
