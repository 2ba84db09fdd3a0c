"""``agl-bench submit``: check a results file, then add it to a leaderboard.

The checks run in this order and stop at the first failure, with a message saying what and where:

1. **schema**: valid JSON (no NaN or Infinity), results ``schema_version`` 1, and the submission
   JSON Schema (types, required keys, every SR and interval in ``[0, 1]``);
2. **known dataset version**: ``dataset.manifest_sha256`` is in the board's ``known_manifests``,
   and the file's manifest id, dataset name and version agree with that record;
3. **episodes**: the manifest (by ``dataset.manifest_id``, or ``--manifest``) has that sha256; the
   protocol uses its grid and full distance set; the records are exactly the split's fixed
   episodes in every trial ``0..T-1``: none missing, none extra, none twice, each with the
   manifest's area, start, goal and distance;
4. **metrics**: every metric is recomputed from the records with :func:`agl_bench.scoring.score`
   and must equal the stated one;
5. **trajectories**: each record is a legal episode: the path starts at the start cell, moves one
   cell per step (or stays put at the border, an invalid action), ends at the first arrival at the
   goal, and its ``success``, ``steps`` and ``final_distance`` follow from the path and budget;
6. **duplicate**: no entry of the board has the same results hash
   (:func:`agl_bench.results.results_hash`).

A display name (``--name``, default the agent's name) must be 1-80 characters without path
separators or control characters. Privileged agents (the oracle) are accepted and shown in their
own section, never ranked. Nothing is written unless every check passes.
"""

from __future__ import annotations

import itertools
import math
import os
import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from agl_bench import __version__
from agl_bench.errors import AglError, LeaderboardError
from agl_bench.io import read_json
from agl_bench.leaderboard.board import board_for_writing, packaged_board, read_board, update_board
from agl_bench.leaderboard.schema import submission_schema, validate
from agl_bench.leaderboard.views import Track, rank_of
from agl_bench.manifest import Manifest, verify_manifest
from agl_bench.results import RESULTS_SCHEMA_VERSION, results_hash
from agl_bench.scoring import score

NAME_MAX = 80
FLOAT_TOLERANCE = 1e-9
_BAD_CATEGORIES = ("Cc", "Cf", "Zl", "Zp")  # control, format (bidi overrides...), line breaks


@dataclass(frozen=True)
class SubmitOutcome:
    """What a submission did.

    Attributes:
        entry: The board entry (as written, or as it would be written on a dry run).
        board: The board file.
        rank: Rank within its section and track (None for privileged entries).
        of: Entries in that section and track.
        written: False on a dry run.
    """

    entry: dict[str, Any]
    board: Path
    rank: int | None
    of: int
    written: bool


# -- names ----------------------------------------------------------------------------------------
def check_name(name: str, what: str = "--name") -> str:
    """Return ``name`` if it can be a display name, else raise naming the bad character."""
    if not isinstance(name, str) or not name.strip():
        raise LeaderboardError(f"{what} must be a non-empty name, got {what}={name!r}")
    if name != name.strip():
        raise LeaderboardError(
            f"{what}={name!r} starts or ends with white space; pass {name.strip()!r}"
        )
    if len(name) > NAME_MAX:
        raise LeaderboardError(f"{what} is {len(name)} characters long; the most is {NAME_MAX}")
    for i, ch in enumerate(name):
        if ch in "/\\" or ch in (os.sep, os.altsep or "/"):
            raise LeaderboardError(
                f"{what}={name!r} holds the path separator {ch!r} at position {i}; names may not "
                f"hold / or \\ (use - instead)"
            )
        if unicodedata.category(ch) in _BAD_CATEGORIES:
            raise LeaderboardError(
                f"{what}={name!r} holds the control character U+{ord(ch):04X} at position {i}; "
                f"use printable characters only"
            )
    if name in (".", ".."):
        raise LeaderboardError(f"{what}={name!r} is not a name; choose a descriptive one")
    return name


# -- 1. schema ------------------------------------------------------------------------------------
def check_schema(doc: Any, where: str) -> dict[str, Any]:
    """Step 1: a results object of schema 1 that follows the submission schema."""
    if not isinstance(doc, dict):
        raise LeaderboardError(f"{where} must hold a JSON object (an agl-bench results file)")
    version = doc.get("schema_version")
    if version != RESULTS_SCHEMA_VERSION:
        raise LeaderboardError(
            f"{where} has schema_version={version!r}; the leaderboard takes results schema "
            f"{RESULTS_SCHEMA_VERSION}. Re-run `agl-bench run` with this agl-bench to regenerate it"
        )
    validate(doc, submission_schema(), where)
    agent_name = doc["agent"]["name"]
    for i, ch in enumerate(agent_name):
        if unicodedata.category(ch) in _BAD_CATEGORIES:
            raise LeaderboardError(
                f"{where}: agent.name={agent_name!r} holds the control character U+{ord(ch):04X} "
                f"at position {i}; agent names are printable"
            )
    protocol = doc["protocol"]
    if len(protocol["seeds"]) != protocol["trials"]:
        raise LeaderboardError(
            f"{where}: protocol.trials={protocol['trials']} but protocol.seeds holds "
            f"{len(protocol['seeds'])} seeds; a run has one seed per trial"
        )
    return doc


# -- 2. known dataset version ---------------------------------------------------------------------
def check_known_manifest(doc: dict[str, Any], board: dict[str, Any], where: str) -> dict[str, Any]:
    """Step 2: the manifest hash is a dataset version the board knows."""
    dataset = doc["dataset"]
    sha = dataset["manifest_sha256"]
    known = board["known_manifests"]
    if sha not in known:
        listed = ", ".join(f"{v['id']} ({k[:12]})" for k, v in sorted(known.items())) or "none"
        raise LeaderboardError(
            f"{where}: dataset.manifest_sha256={sha[:12]}... (manifest_id="
            f"{dataset['manifest_id']!r}) is not a dataset version this leaderboard knows "
            f"(known: {listed}). Run on a known manifest; a maintainer adds a new one with "
            f"`agl-bench submit --register-manifest PATH`"
        )
    record: dict[str, Any] = known[sha]
    for field, key in (("manifest_id", "id"), ("name", "dataset"), ("version", "version")):
        if dataset[field] != record[key]:
            raise LeaderboardError(
                f"{where}: dataset.{field}={dataset[field]!r}, but manifest {sha[:12]} is "
                f"{key}={record[key]!r} on the leaderboard; the file was edited after the run"
            )
    return record


# -- 3. episodes ----------------------------------------------------------------------------------
def _resolve(doc: dict[str, Any], manifest: Manifest | str | None, where: str) -> Manifest:
    if isinstance(manifest, Manifest):
        m = manifest
    else:
        from agl_bench.datasets import resolve_manifest

        spec = manifest or doc["dataset"]["manifest_id"]
        try:
            m = resolve_manifest(spec, quiet=True)
        except AglError as exc:
            raise LeaderboardError(
                f"{where}: cannot load its manifest {spec!r} to check the episodes ({exc}); "
                f"pass --manifest PATH with the manifest the run used"
            ) from None
    sha = doc["dataset"]["manifest_sha256"]
    if m.sha256 != sha:
        raise LeaderboardError(
            f"{where} was made on manifest {sha[:12]}, but {m.path} has sha256 {m.sha256[:12]}; "
            f"pass --manifest PATH with the manifest the run used"
        )
    return m


def check_episodes(doc: dict[str, Any], manifest: Manifest, where: str) -> None:
    """Step 3: the records are exactly the manifest's episodes for the split and protocol."""
    from agl_bench.evaluate import select_episodes

    protocol, split = doc["protocol"], doc["dataset"]["split"]
    grid = manifest.grid
    if (protocol["grid"]["rows"], protocol["grid"]["cols"]) != (grid.rows, grid.cols):
        raise LeaderboardError(
            f"{where}: protocol.grid={protocol['grid']} but manifest {manifest.id} has a "
            f"{grid.label()} grid"
        )
    if list(protocol["distances"]) != list(manifest.distances):
        raise LeaderboardError(
            f"{where}: protocol.distances={protocol['distances']}; the leaderboard ranks the "
            f"full distance set of manifest {manifest.id}, {list(manifest.distances)}: re-run "
            f"without --distances"
        )
    if protocol["modality"] not in manifest.modalities:
        raise LeaderboardError(
            f"{where}: protocol.modality={protocol['modality']!r}, but manifest {manifest.id} "
            f"has only {list(manifest.modalities)} goals"
        )
    try:
        expected, _ = select_episodes(manifest, split, protocol["distances"])
    except AglError as exc:
        raise LeaderboardError(f"{where}: dataset.split={split!r}: {exc}") from None
    by_id = {e.episode_id: e for e in expected}
    trials = int(protocol["trials"])
    seen: dict[tuple[int, str], int] = {}
    for i, rec in enumerate(doc["episodes"]):
        eid, trial = rec["episode_id"], rec["trial"]
        at = f"{where}: episodes[{i}] (episode_id={eid!r}, trial={trial})"
        if trial >= trials:
            raise LeaderboardError(
                f"{at}: trial={trial}, but protocol.trials={trials} (trials 0..{trials - 1})"
            )
        episode = by_id.get(eid)
        if episode is None:
            raise LeaderboardError(
                f"{at} is not an episode of split {split!r} of manifest {manifest.id} (an extra "
                f"record); submit the records of the manifest's episodes only"
            )
        if (trial, eid) in seen:
            raise LeaderboardError(
                f"{at} appears twice in trial {trial} (first at episodes[{seen[(trial, eid)]}]); "
                f"each episode is run once per trial"
            )
        seen[(trial, eid)] = i
        facts = {
            "area_id": episode.area_id,
            "distance": episode.distance,
            "start": list(episode.start),
            "goal": list(episode.goal),
        }
        for key, value in facts.items():
            if rec[key] != value:
                raise LeaderboardError(
                    f"{at}: {key}={rec[key]!r}, but the manifest's episode has {key}={value!r}; "
                    f"the record was edited after the run"
                )
    for trial in range(trials):
        missing = [eid for eid in by_id if (trial, eid) not in seen]
        if missing:
            raise LeaderboardError(
                f"{where}: trial {trial} lacks {len(missing)} of the {len(by_id)} episodes of "
                f"split {split!r} of manifest {manifest.id} (first missing: {missing[0]!r}); a "
                f"leaderboard run covers every episode in every trial"
            )


# -- 4. metrics -----------------------------------------------------------------------------------
def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def first_difference(stated: Any, recomputed: Any, where: str) -> str | None:
    """The first place where ``stated`` differs from ``recomputed`` (floats within 1e-9)."""
    if isinstance(recomputed, dict):
        if not isinstance(stated, dict):
            return f"{where} is {stated!r}, recomputed {recomputed!r}"
        for key in recomputed:
            if key not in stated:
                return f"{where}.{key} is missing (recomputed: {recomputed[key]!r})"
            found = first_difference(stated[key], recomputed[key], f"{where}.{key}")
            if found:
                return found
        extra = sorted(set(stated) - set(recomputed))
        if extra:
            return f"{where}.{extra[0]} is not a metric agl-bench computes, so it cannot be checked"
        return None
    if isinstance(recomputed, list):
        if not isinstance(stated, list) or len(stated) != len(recomputed):
            return f"{where} is {stated!r}, recomputed {recomputed!r}"
        for i, (a, b) in enumerate(zip(stated, recomputed, strict=True)):
            found = first_difference(a, b, f"{where}[{i}]")
            if found:
                return found
        return None
    if _is_number(recomputed) and _is_number(stated):
        if math.isclose(float(stated), float(recomputed), rel_tol=0.0, abs_tol=FLOAT_TOLERANCE):
            return None
        return f"{where} states {stated!r}, but the episodes give {recomputed!r}"
    if stated != recomputed or type(stated) is not type(recomputed):
        return f"{where} states {stated!r}, but the episodes give {recomputed!r}"
    return None


def check_metrics(doc: dict[str, Any], where: str) -> dict[str, Any]:
    """Step 4: recompute every metric from the records; the stated ones must agree."""
    recomputed = score(doc["episodes"], doc["protocol"]["distances"])
    found = first_difference(doc["metrics"], recomputed, "metrics")
    if found:
        raise LeaderboardError(
            f"{where}: {found}. The stated metrics differ from those recomputed from its "
            f"per-episode records, so the file was changed after the run; submit the file "
            f"`agl-bench run` wrote"
        )
    return recomputed


# -- 5. trajectories ------------------------------------------------------------------------------
def check_trajectories(doc: dict[str, Any], where: str) -> None:
    """Step 5: every record is an episode the rules allow."""
    rows, cols = doc["protocol"]["grid"]["rows"], doc["protocol"]["grid"]["cols"]
    budget = doc["protocol"]["budget"]
    n_cells = rows * cols
    for i, rec in enumerate(doc["episodes"]):
        at = f"{where}: episodes[{i}] (episode_id={rec['episode_id']!r}, trial={rec['trial']})"
        path, steps = rec["path"], rec["steps"]
        (sr, sc), (gr, gc) = rec["start"], rec["goal"]
        goal = gr * cols + gc
        if not 1 <= steps <= budget:
            raise LeaderboardError(f"{at}: steps={steps}, but an episode takes 1..B={budget} steps")
        if len(path) != steps + 1:
            raise LeaderboardError(
                f"{at}: path holds {len(path)} cells but steps={steps} (a path is the start and "
                f"one cell per step)"
            )
        if path[0] != sr * cols + sc:
            raise LeaderboardError(f"{at}: path starts at cell {path[0]}, not at the start cell")
        for t, (a, b) in enumerate(itertools.pairwise(path), 1):
            if not (0 <= a < n_cells and 0 <= b < n_cells):
                raise LeaderboardError(f"{at}: path step {t} leaves the {rows}x{cols} grid")
            (ar, ac), (br, bc) = divmod(a, cols), divmod(b, cols)
            moved = abs(ar - br) + abs(ac - bc)
            on_border = ar in (0, rows - 1) or ac in (0, cols - 1)
            if moved > 1 or (moved == 0 and not on_border):
                raise LeaderboardError(
                    f"{at}: path step {t} goes from cell {a} to cell {b}; a step moves to a "
                    f"neighbouring cell, or stays at the border (an invalid action)"
                )
            if a == goal:
                raise LeaderboardError(
                    f"{at}: the path reaches the goal at step {t - 1} and goes on; an episode "
                    f"ends when the agent reaches the goal"
                )
        reached = path[-1] == goal
        if rec["success"] != reached:
            raise LeaderboardError(
                f"{at}: success={rec['success']}, but the path ends at cell {path[-1]} and the "
                f"goal is cell {goal}; the record was edited after the run"
            )
        if not reached and steps != budget:
            raise LeaderboardError(
                f"{at}: failed after steps={steps}; a failed episode runs the full budget "
                f"B={budget}"
            )
        fr, fc = divmod(path[-1], cols)
        final = abs(fr - gr) + abs(fc - gc)
        if rec["final_distance"] != final:
            raise LeaderboardError(
                f"{at}: final_distance={rec['final_distance']}, but the path ends {final} cells "
                f"from the goal"
            )


# -- the entry ------------------------------------------------------------------------------------
def _text_or_none(value: Any) -> str | None:
    return value if isinstance(value, str) else None


def make_entry(
    doc: dict[str, Any],
    manifest: Manifest,
    metrics: dict[str, Any],
    name: str,
    submitted: str,
) -> dict[str, Any]:
    """The verified board entry of a checked results document."""
    digest = results_hash(doc)
    protocol, dataset, prov = doc["protocol"], doc["dataset"], doc["provenance"]
    keep = ("sr", "n", "successes", "ci_low", "ci_high", "spl")
    return {
        "id": f"v-{digest[:16]}",
        "kind": "verified",
        "name": name,
        "agent": {
            "name": doc["agent"]["name"],
            "privileged": doc["agent"]["privileged"],
            "stochastic": doc["agent"]["stochastic"],
        },
        "track": {
            "dataset": manifest.dataset,
            "dataset_version": manifest.version,
            "manifest_id": manifest.id,
            "manifest_sha256": manifest.sha256,
            "split": dataset["split"],
            "grid": {"rows": manifest.grid.rows, "cols": manifest.grid.cols},
            "budget": protocol["budget"],
            "modality": protocol["modality"],
            "distances": list(protocol["distances"]),
        },
        "trials": protocol["trials"],
        "seeds": list(protocol["seeds"]),
        "sr": metrics["sr"],
        "spl": metrics["spl"],
        "n": metrics["n"],
        "trial_sr_mean": metrics["trial_sr_mean"],
        "trial_sr_std": metrics["trial_sr_std"],
        "per_distance": {c: {k: m[k] for k in keep} for c, m in metrics["per_distance"].items()},
        "results_sha256": digest,
        "submitted": submitted,
        "checked_by": f"agl-bench {__version__}",
        "provenance": {
            key: _text_or_none(prov.get(key))
            for key in ("agl_bench_version", "git_commit", "started")
        },
    }


def verify_results(
    doc: Any,
    board: dict[str, Any],
    manifest: Manifest | str | None = None,
    name: str | None = None,
    where: str = "results file",
    submitted: str | None = None,
) -> dict[str, Any]:
    """Run checks 1-5 on a parsed results document; return the entry it would become.

    Args:
        doc: The parsed results file.
        board: The leaderboard (for its known manifests).
        manifest: The manifest (loaded, or a path or id); default ``dataset.manifest_id``.
        name: Display name (default: the agent's name).
        where: How messages name the file.
        submitted: Submission time (default: now, UTC).
    """
    if name is not None:
        check_name(name)
    checked = check_schema(doc, where)
    check_known_manifest(checked, board, where)
    m = _resolve(checked, manifest, where)
    check_episodes(checked, m, where)
    metrics = check_metrics(checked, where)
    check_trajectories(checked, where)
    display = check_name(name if name is not None else checked["agent"]["name"], "name")
    when = submitted or datetime.now(timezone.utc).isoformat(timespec="seconds")
    return make_entry(checked, m, metrics, display, when)


def _add(entry: dict[str, Any], where: str) -> Any:
    def change(board: dict[str, Any]) -> tuple[None, bool]:
        sha = entry["track"]["manifest_sha256"]
        if sha not in board["known_manifests"]:
            raise LeaderboardError(
                f"{where}: manifest {sha[:12]} was removed from the leaderboard while checking; "
                f"submit again"
            )
        for other in board["entries"]:
            if other.get("results_sha256") == entry["results_sha256"]:
                raise LeaderboardError(
                    f"{where} is already on the leaderboard as {other['name']!r} (id "
                    f"{other['id']}, submitted {other['submitted']}): same results hash "
                    f"{entry['results_sha256'][:12]}; a result is listed once"
                )
        board["entries"].append(entry)
        return None, True

    return change


def submit(
    results: str | os.PathLike[str],
    leaderboard: str | os.PathLike[str] | None = None,
    name: str | None = None,
    manifest: Manifest | str | None = None,
    dry_run: bool = False,
    submitted: str | None = None,
) -> SubmitOutcome:
    """Check ``results`` (steps 1-6) and add it to the board at ``leaderboard``.

    Args:
        results: The results file.
        leaderboard: The writable board (default ``$AGL_BENCH_HOME/leaderboard.json``, created
            from the packaged board on the first successful submission).
        name: Display name (default: the agent's name).
        manifest: The manifest the run used (default: resolved by ``dataset.manifest_id``).
        dry_run: Check only; write nothing.
        submitted: Submission time (default: now, UTC).
    """
    if name is not None:
        check_name(name)
    board_path = board_for_writing(leaderboard)
    board = read_board(board_path) if board_path.exists() else packaged_board()
    where = str(results)
    doc = read_json(results, "results file", LeaderboardError)
    entry = verify_results(doc, board, manifest, name, where, submitted)
    change = _add(entry, where)
    if dry_run:
        change(board)  # the duplicate check, on a copy that is never written
        written = False
    else:
        update_board(board_path, change)
        board = read_board(board_path)
        written = True
    rank, of = rank_of(board["entries"], entry["id"])
    return SubmitOutcome(entry, board_path, rank, of, written)


# -- known manifests ------------------------------------------------------------------------------
def manifest_record(manifest: Manifest) -> dict[str, Any]:
    """The ``known_manifests`` record of a manifest."""
    return {
        "id": manifest.id,
        "dataset": manifest.dataset,
        "version": manifest.version,
        "grid": {"rows": manifest.grid.rows, "cols": manifest.grid.cols},
        "distances": list(manifest.distances),
        "splits": {s: i.n_episodes for s, i in manifest.splits.items() if i.episodes},
    }


def register_manifest(
    spec: Manifest | str | os.PathLike[str], leaderboard: str | os.PathLike[str] | None = None
) -> tuple[Manifest, Path, bool]:
    """Add a manifest to the board's known dataset versions, after verifying every file.

    Returns ``(manifest, board path, added)``; ``added`` is False when it was known already.
    """
    if isinstance(spec, Manifest):
        manifest = spec
    else:
        from agl_bench.datasets import resolve_manifest

        manifest = resolve_manifest(str(spec), quiet=True)
    report = verify_manifest(manifest.path)
    if not report.ok:
        raise LeaderboardError(
            f"manifest {manifest.path} fails verification ({report.problems[0]}); rebuild it with "
            f"`agl-bench build` before registering it"
        )
    record = manifest_record(manifest)
    board_path = board_for_writing(leaderboard)

    def change(board: dict[str, Any]) -> tuple[bool, bool]:
        known = board["known_manifests"]
        if manifest.sha256 in known:
            return False, False
        clash = [k for k, v in known.items() if v["id"] == manifest.id]
        if clash:
            raise LeaderboardError(
                f"the leaderboard knows another manifest with id {manifest.id!r} (sha256 "
                f"{clash[0][:12]}, this one {manifest.sha256[:12]}); versions are immutable: "
                f"build the new content as a new --version"
            )
        known[manifest.sha256] = record
        return True, True

    added = update_board(board_path, change)
    return manifest, board_path, added


def tracks_of(entries: Sequence[dict[str, Any]]) -> list[Track]:
    """The distinct tracks of some entries."""
    return sorted({Track.of(e) for e in entries}, key=Track.sort_key)
