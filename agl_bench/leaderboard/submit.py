"""``agl-bench submit``: check a results file, then add it to a leaderboard.

The checks run in this order and stop at the first failure, with a message saying what and where:

1. **schema**: valid JSON (no NaN, Infinity or ``1e999``) within the limits of
   :func:`agl_bench.score.results.results_limits` (size, nesting, strings, integers), results
   ``schema_version`` 1, and the submission JSON Schema (types, required keys, every SR and
   interval in ``[0, 1]``); integer fields written ``10.0`` are read as the integers they are;
2. **known dataset version**: ``dataset.manifest_sha256`` is in the board's ``known_manifests``,
   and the file's manifest id, dataset name and version agree with that record;
3. **episodes**: the manifest (by ``dataset.manifest_id``, or ``--manifest``) has that sha256; the
   protocol's ``track`` (a file without one: the paper track) is the manifest's; the protocol
   uses its grid, the track's budget on that grid and the full distance set; the goal modality
   is one the manifest has and (for an agent registered here) one the agent's class takes;
   the records are exactly the split's fixed
   episodes in every trial ``0..T-1``: none missing, none extra, none twice, each with the
   manifest's area, start, goal and distance;
4. **metrics**: every metric is recomputed from the records with
   :func:`agl_bench.score.scoring.score`,
   with the aggregation of the file's track (:func:`agl_bench.score.results.rescore`), and must
   equal
   the stated one;
5. **trajectories**: each record is a legal episode: the path starts at the start cell, moves one
   cell per step (or stays put at the border, an invalid action), ends at the first arrival at the
   goal, and its ``success``, ``steps`` and ``final_distance`` follow from the path and budget;
6. **reproduction** (only with ``--reproduce``): :func:`agl_bench.run.reproduce.reproduce` re-runs
   the recorded agent under the recorded protocol; every per-episode record must be identical;
   then the agent checker runs on it, in this process as the re-run did, and every check must
   pass;
7. **duplicate**: no entry of the board has the same results hash
   (:func:`agl_bench.score.results.results_hash`) or the same records hash
   (:func:`agl_bench.score.results.records_hash`: the canonical records, which leave out the seeds,
   the agent's name and settings, the record order and extra record keys). A reproduced
   submission of a result listed as self-reported upgrades that entry to the reproduced tier
   instead.

**Tiers.** An entry that passed step 6 is ``reproduced``; every other one is ``self-reported``
(its records are consistent and legal, but agl-bench did not see the agent produce them). Boards
written before tiers existed read as self-reported. With ``--evaluate`` the keeper evaluates the
agent itself, isolated and checked, on private episodes (and a private world for synthetic
manifests): such an entry is ``evaluated`` and carries the keeper's SR and intervals beside the
submitted ones (:mod:`agl_bench.leaderboard.evaluated`).

**Privilege.** When the agent's name is registered here (a built-in agent, or an installed
plug-in), whether it is privileged is read from its class, whatever the file says; a file that
states otherwise is still accepted, placed by the class's value, and the entry keeps the stated
value as ``agent.stated_privileged``. An agent unknown here keeps the file's value
(``agent.privilege_from = "results file"``); such an entry cannot be reproduced here either.

A display name (``--name``, default the agent's name) must be 1-80 characters without path
separators or control characters. Privileged agents (the oracle) are accepted and shown in their
own section, never ranked. Nothing is written unless every check passes.
"""

from __future__ import annotations

import copy
import math
import os
import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from agl_bench._version import __version__
from agl_bench.core.errors import AglError, LeaderboardError
from agl_bench.core.protocol import Grid, path_problem
from agl_bench.core.tracks import Track as ProtocolTrack
from agl_bench.core.tracks import track_from
from agl_bench.data.io import check_json_bounds, read_json
from agl_bench.data.manifest import Manifest, verify_manifest
from agl_bench.leaderboard.board import board_for_writing, packaged_board, read_board, update_board
from agl_bench.leaderboard.schema import submission_schema, validate
from agl_bench.leaderboard.views import rank_of
from agl_bench.score.results import (
    RESULTS_SCHEMA_VERSION,
    blind_refs_for,
    canonical_record,
    evaluated_reference,
    integral,
    records_hash,
    rescore,
    results_hash,
    results_limits,
)

NAME_MAX = 80
#: Reference keys that depend on a results file's episodes: each, when stated, must equal the value
#: recomputed from the file's records (:func:`agl_bench.score.results.evaluated_reference`).
EVALUATED_KEYS = (
    "blind_sr_evaluated",
    "blind_sr_evaluated_mean",
    "blind_sr_evaluated_pooled",
    "blind_sr_evaluated_bins",
    "blind_sr_bin_optimum",
    "normalized_against",
)
FLOAT_TOLERANCE = 1e-9
EVALUATED = "evaluated"
REPRODUCED = "reproduced"
SELF_REPORTED = "self-reported"
TIERS = (EVALUATED, REPRODUCED, SELF_REPORTED)
#: A tier's standing: a result already listed moves up, never down.
_STANDING = {SELF_REPORTED: 0, REPRODUCED: 1, EVALUATED: 2}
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
        notes: What the submitter should know (e.g. a privilege the file stated otherwise).
        upgraded: True when a self-reported entry of the same result became reproduced.
    """

    entry: dict[str, Any]
    board: Path
    rank: int | None
    of: int
    written: bool
    notes: tuple[str, ...] = ()
    upgraded: bool = False


def tier_of(entry: dict[str, Any]) -> str:
    """``evaluated``, ``reproduced`` or ``self-reported`` (no tier: self-reported)."""
    tier = entry.get("tier")
    return tier if tier in (EVALUATED, REPRODUCED) else SELF_REPORTED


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
    check_json_bounds(doc, results_limits(), where, LeaderboardError)
    validate(doc, submission_schema(), where)
    # Integer fields written as 10.0 are the integers they mean (the schema accepts them).
    doc = {
        **doc,
        "protocol": integral(doc["protocol"]),
        "episodes": [canonical_record(rec) for rec in doc["episodes"]],
    }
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
        from agl_bench.data.datasets import resolve_manifest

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
    from agl_bench.run.spec import select_episodes

    protocol, split = doc["protocol"], doc["dataset"]["split"]
    stated = results_track(doc, where)
    if stated.label() != manifest.track.label():
        raise LeaderboardError(
            f"{where}: protocol.track is {stated.label()}, but manifest {manifest.id} holds "
            f"{manifest.track.label()}-track episodes; tracks are never mixed: submit the file "
            f"`agl-bench run` wrote on this manifest"
        )
    grid = manifest.grid
    if (protocol["grid"]["rows"], protocol["grid"]["cols"]) != (grid.rows, grid.cols):
        raise LeaderboardError(
            f"{where}: protocol.grid={protocol['grid']} but manifest {manifest.id} has a "
            f"{grid.label()} grid"
        )
    budget = manifest.track.budget_for(grid)
    if protocol["budget"] != budget:
        track = manifest.track
        raise LeaderboardError(
            f"{where}: protocol.budget={protocol['budget']}, but manifest {manifest.id} is on the "
            f"{track.name} track v{track.version} ({grid.label()} grid, B={budget}); the "
            f"leaderboard ranks the track's budget only: re-run without --budget"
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


def results_track(doc: dict[str, Any], where: str) -> ProtocolTrack:
    """The track a results file records (``protocol.track``; none: the paper track)."""
    try:
        return track_from(doc["protocol"])
    except AglError as exc:
        raise LeaderboardError(f"{where}: protocol.track: {exc}") from None


def check_metrics(doc: dict[str, Any], where: str) -> dict[str, Any]:
    """Step 4: recompute every metric from the records (with the aggregation of the file's
    track); the stated ones must agree."""
    results_track(doc, where)
    refs = blind_refs_for(doc["protocol"])
    reference = doc.get("reference", {})
    stated = {"reference.blind_sr": (reference.get("blind_sr"), refs["sr"])}
    if refs["pooled"] is not None:
        stated["reference.blind_sr_pooled"] = (reference.get("blind_sr_pooled"), refs["pooled"])
        stated["reference.blind_sr_bins"] = (reference.get("blind_sr_bins"), refs["bins"])
    for key, (value, exact) in stated.items():
        if value is None:
            continue
        found = first_difference(value, exact, key)
        if found:
            raise LeaderboardError(
                f"{where}: {found}; that is not the exact blind reference of this track, grid, "
                f"budget and distance set, so the file was changed after the run"
            )
    evaluated = evaluated_reference(doc)
    for key in EVALUATED_KEYS:
        if reference.get(key) is None:
            continue
        found = first_difference(reference[key], evaluated.get(key), f"reference.{key}")
        if found:
            raise LeaderboardError(
                f"{where}: {found}; that is not the blind optimum on the file's own episodes, so "
                "the file was changed after the run"
            )
    recomputed = rescore(doc)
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
        problem = path_problem(Grid(rows, cols), path, (sr, sc), (gr, gc), budget)
        if problem is not None:
            raise LeaderboardError(f"{at}: {problem}")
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


# -- privilege ------------------------------------------------------------------------------------
def check_privilege(agent: dict[str, Any], where: str) -> dict[str, Any]:
    """The entry's ``agent`` block; privilege from the registered class when the agent is known.

    ``privilege_from`` says where the value came from: ``registry`` (a built-in agent, or a
    plug-in installed here, declared in its code) or ``results file`` (an agent unknown here:
    the file's word). A registered agent whose file states another value keeps that value as
    ``stated_privileged``; the entry is placed by the class's value.
    """
    from agl_bench.run.agent_record import registry_class, registry_origin

    name = agent.get("registry_name") or agent["name"]
    stated = bool(agent["privileged"])
    block: dict[str, Any] = {
        "name": agent["name"],
        "privileged": stated,
        "stochastic": agent["stochastic"],
    }
    origin = registry_origin(name) if isinstance(name, str) else None
    if origin is None:
        block["privilege_from"] = "results file"
        return block
    try:
        cls = registry_class(name)
    except AglError as exc:
        raise LeaderboardError(
            f"{where}: agent.name={name!r} is a registered agent here ({origin}), but it cannot "
            f"be loaded to read whether it is privileged ({exc}); repair that install and submit "
            f"again"
        ) from None
    actual = bool(getattr(cls, "privileged", False))
    block.update(privileged=actual, privilege_from="registry", origin=origin)
    if actual != stated:
        block["stated_privileged"] = stated
    return block


def check_agent_modality(doc: dict[str, Any], where: str) -> None:
    """The goal modality must be one the agent takes, when the agent is registered here (its
    class's ``modalities``): an aerial-only agent on text goals was relabelled after the run."""
    from agl_bench.run.agent_record import registry_class, registry_origin

    agent, modality = doc["agent"], doc["protocol"]["modality"]
    name = agent.get("registry_name") or agent["name"]
    origin = registry_origin(name) if isinstance(name, str) else None
    if origin is None:
        return
    try:
        allowed = getattr(registry_class(name), "modalities", None)
    except AglError:
        return  # check_privilege says what is wrong with that install
    if isinstance(allowed, tuple | list) and allowed and modality not in allowed:
        raise LeaderboardError(
            f"{where}: protocol.modality={modality!r}, but agent {name!r} ({origin}) takes only "
            f"{list(allowed)} goals, so the run cannot have been on {modality} goals; submit the "
            f"file `agl-bench run` wrote"
        )


def privilege_note(entry: dict[str, Any]) -> str | None:
    """A sentence for the submitter when the file's privilege was overruled, else None."""
    agent = entry["agent"]
    if "stated_privileged" not in agent:
        return None
    stated = "true" if agent["stated_privileged"] else "false"
    origin = agent.get("origin", "registry")
    if agent["privileged"]:
        placed = "placed among the privileged upper bounds (not ranked)"
    else:
        placed = "ranked as a method"
    return (
        f"agent.privileged={stated} in the results file, but agent {agent['name']!r} ({origin}) "
        f"declares privileged={str(agent['privileged']).lower()} in its code: {placed}"
    )


# -- the entry ------------------------------------------------------------------------------------
def _text_or_none(value: Any) -> str | None:
    return value if isinstance(value, str) else None


def normalized_mean(metrics: dict[str, Any]) -> float | None:
    """The mean normalized score of some metrics (``metrics.normalized``), when it is a number."""
    value: Any = metrics.get("normalized")
    if isinstance(value, dict):
        value = value.get("mean", value.get("sr"))
    return float(value) if _is_number(value) else None


def entry_reference(doc: dict[str, Any], distances: Sequence[int]) -> dict[str, Any]:
    """The blind reference of a results file (``reference.blind_sr`` per C and its mean), when
    it has one; empty otherwise."""
    reference = doc.get("reference")
    if not isinstance(reference, dict):
        return {}
    out: dict[str, Any] = {}
    blind = reference.get("blind_sr")
    if isinstance(blind, dict):
        per_c = {str(c): blind[str(c)] for c in distances if _is_number(blind.get(str(c)))}
        if per_c:
            out["blind_sr"] = per_c
    if out and _is_number(reference.get("blind_sr_mean")):
        out["blind_sr_mean"] = reference["blind_sr_mean"]
    if out and _is_number(reference.get("blind_sr_pooled")):
        out["blind_sr_pooled"] = reference["blind_sr_pooled"]
        bins = reference.get("blind_sr_bins")
        if isinstance(bins, dict):
            out["blind_sr_bins"] = {str(k): v for k, v in bins.items() if _is_number(v)}
    if out and isinstance(reference.get("blind_exact"), bool):
        out["blind_exact"] = reference["blind_exact"]
    # The blind optimum on the file's evaluated episodes (checked against its records).
    for key in ("blind_sr_evaluated_mean", "blind_sr_evaluated_pooled"):
        if out and _is_number(reference.get(key)):
            out[key] = reference[key]
    return out


def make_entry(
    doc: dict[str, Any],
    manifest: Manifest,
    metrics: dict[str, Any],
    name: str,
    submitted: str,
    where: str = "results file",
) -> dict[str, Any]:
    """The verified board entry of a checked results document (tier ``self-reported``)."""
    digest = results_hash(doc)
    protocol, dataset, prov = doc["protocol"], doc["dataset"], doc["provenance"]
    keep = ("sr", "n", "successes", "ci_low", "ci_high", "spl")
    entry: dict[str, Any] = {
        "id": f"v-{digest[:16]}",
        "kind": "verified",
        "tier": SELF_REPORTED,
        "name": name,
        "agent": check_privilege(doc["agent"], where),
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
            "protocol_track": manifest.track.ref(),
        },
        "trials": protocol["trials"],
        "seeds": list(protocol["seeds"]),
        "sr": metrics["sr"],
        "spl": metrics["spl"],
        "n": metrics["n"],
        "trial_sr_mean": metrics["trial_sr_mean"],
        "trial_sr_std": metrics["trial_sr_std"],
        "per_distance": {
            c: {k: m[k] for k in keep if k in m} for c, m in metrics["per_distance"].items()
        },
        "results_sha256": digest,
        "records_sha256": records_hash(doc),
        "submitted": submitted,
        "checked_by": f"agl-bench {__version__}",
        "provenance": {
            key: _text_or_none(prov.get(key))
            for key in ("agl_bench_version", "git_commit", "started")
        },
    }
    if isinstance(metrics.get("per_bin"), dict):
        entry["aggregation"] = metrics.get("aggregation")
        entry["per_bin"] = {
            b: {k: m[k] for k in keep if k in m} for b, m in metrics["per_bin"].items()
        }
        for key in ("sr_ci_low", "sr_ci_high"):
            if _is_number(metrics.get(key)):
                entry[key] = metrics[key]
    norm = normalized_mean(metrics)
    if norm is not None:
        entry["normalized"] = norm
    if isinstance(metrics.get("ci_method"), str):
        entry["ci_method"] = metrics["ci_method"]
    reference = entry_reference(doc, protocol["distances"])
    if reference:
        entry["reference"] = reference
    return entry


# -- 6. reproduction ------------------------------------------------------------------------------
def check_reproduced(
    doc: dict[str, Any], manifest: Manifest, where: str, checkpoint: str | None = None
) -> Any:
    """Step 6: re-run the agent; every record must be identical. Returns the report."""
    from agl_bench.run.reproduce import reproduce

    try:
        report = reproduce(doc, manifest, checkpoint=checkpoint, where=where)
    except LeaderboardError:
        raise
    except AglError as exc:
        raise LeaderboardError(
            f"{exc} (--reproduce could not re-run it; submit without --reproduce to list it as "
            f"self-reported)"
        ) from None
    if not report.ok:
        raise LeaderboardError(
            f"{where}: {report.summary()}. The records are not what agent "
            f"{report.agent!r} produces on this install, so the result cannot enter the "
            f"reproduced tier; submit the file `agl-bench run` wrote, or submit without "
            f"--reproduce to list it as self-reported"
        )
    return report


def run_checks(
    doc: dict[str, Any], manifest: Manifest, where: str, checkpoint: str | None = None
) -> str:
    """The agent checker on the recorded agent, in this process as the re-run was (a reproduced
    entry must keep the benchmark's rules, not only repeat its records; a check in a sandbox
    would not see what an in-process re-run lets an agent reach); what ran, or a
    :class:`LeaderboardError` naming the first failed check."""
    from agl_bench.run.check import agent_for_check, check_agent
    from agl_bench.run.reproduce import recorded_agent

    name, kwargs = recorded_agent(doc["agent"], checkpoint, where)
    protocol = doc["protocol"]
    try:
        agent, ran, _ = agent_for_check(name, kwargs, "none", manifest)
    except AglError as exc:
        raise LeaderboardError(
            f"{where}: the agent checker could not build {name!r}: {exc}"
        ) from None
    try:
        report = check_agent(
            agent,
            manifest,
            split=str(doc["dataset"]["split"]),
            budget=int(protocol["budget"]),
            modality=str(protocol["modality"]),
            name=name,
        )
    finally:
        close = getattr(agent, "close", None)
        if callable(close) and ran.startswith("isolated"):
            close()
    failed = report.failures()
    if failed:
        raise LeaderboardError(
            f"{where}: agent {name!r} fails the agent checker ({failed[0].name}: "
            f"{failed[0].message}); a reproduced entry must keep the benchmark's rules "
            f"(`agl-bench check-agent {name}` shows every check)"
        )
    passed = sum(1 for r in report.results if r.status == "pass")
    return f"{passed} checks passed, {ran}"


def mark_reproduced(entry: dict[str, Any], n_records: int, when: str) -> dict[str, Any]:
    """Put ``entry`` in the reproduced tier (in place) and return it."""
    entry["tier"] = REPRODUCED
    entry["reproduction"] = {
        "checked_by": f"agl-bench {__version__}",
        "records": n_records,
        "when": when,
    }
    return entry


def verify_results(
    doc: Any,
    board: dict[str, Any],
    manifest: Manifest | str | None = None,
    name: str | None = None,
    where: str = "results file",
    submitted: str | None = None,
    reproduce: bool = False,
    checkpoint: str | None = None,
    evaluate: bool = False,
    isolate: str = "auto",
    say: Any = None,
) -> dict[str, Any]:
    """Run checks 1-5 (and 6 with ``reproduce``, the evaluation with ``evaluate``) on a parsed
    results document; return the entry it would become.

    Args:
        doc: The parsed results file.
        board: The leaderboard (for its known manifests).
        manifest: The manifest (loaded, or a path or id); default ``dataset.manifest_id``.
        name: Display name (default: the agent's name).
        where: How messages name the file.
        submitted: Submission time (default: now, UTC).
        reproduce: Re-run the agent; the entry is ``reproduced`` when every record is
            identical, and the submission is refused otherwise.
        checkpoint: With ``reproduce``: the checkpoint folder to load instead of the recorded
            path (its sha256 must match the recorded one).
        evaluate: Evaluate the agent here (:mod:`agl_bench.leaderboard.evaluated`): isolated,
            checked, on private episodes and, for a synthetic manifest, a private world; the
            entry is ``evaluated`` when every check passes, and refused otherwise.
        isolate: With ``evaluate``: the sandbox (``auto``, ``bwrap`` or ``unshare``).
        say: With ``evaluate``: a callable that receives progress lines.
    """
    if name is not None:
        check_name(name)
    checked = check_schema(doc, where)
    check_known_manifest(checked, board, where)
    m = _resolve(checked, manifest, where)
    check_episodes(checked, m, where)
    check_agent_modality(checked, where)
    metrics = check_metrics(checked, where)
    check_trajectories(checked, where)
    display = check_name(name if name is not None else checked["agent"]["name"], "name")
    when = submitted or datetime.now(timezone.utc).isoformat(timespec="seconds")
    entry = make_entry(checked, m, metrics, display, when, where)
    if reproduce:
        # A duplicate fails before the long re-run (a self-reported one would be upgraded).
        _add({**entry, "tier": REPRODUCED}, where)(copy.deepcopy(board))
        report = check_reproduced(checked, m, where, checkpoint)
        checks = run_checks(checked, m, where, checkpoint)
        mark_reproduced(entry, report.n_records, when)
        entry["reproduction"]["checks"] = checks
    if evaluate:
        from agl_bench.leaderboard.evaluated import evaluate_submission

        _add({**entry, "tier": EVALUATED}, where)(copy.deepcopy(board))  # a duplicate: now
        entry["evaluation"] = evaluate_submission(checked, m, where, isolate, say=say)
        entry["tier"] = EVALUATED
    return entry


def _add(entry: dict[str, Any], where: str) -> Any:
    """The board change that adds ``entry``; it returns the upgraded entry or None."""

    def change(board: dict[str, Any]) -> tuple[dict[str, Any] | None, bool]:
        sha = entry["track"]["manifest_sha256"]
        if sha not in board["known_manifests"]:
            raise LeaderboardError(
                f"{where}: manifest {sha[:12]} was removed from the leaderboard while checking; "
                f"submit again"
            )
        entries = board["entries"]
        for i, other in enumerate(entries):
            same_claim = other.get("results_sha256") == entry["results_sha256"]
            records = entry.get("records_sha256")
            same_records = records is not None and other.get("records_sha256") == records
            if not (same_claim or same_records):
                continue
            if _STANDING[tier_of(entry)] > _STANDING[tier_of(other)]:
                # Same result, now reproduced or evaluated: it moves up and keeps its name.
                upgraded = {**entry, "name": other["name"], "submitted": other["submitted"]}
                entries[i] = upgraded
                return upgraded, True
            what = (
                f"same results hash {entry['results_sha256'][:12]}"
                if same_claim
                else f"the same episode records (records hash {str(records)[:12]}; "
                f"the seeds, agent name and settings, record order and extra keys do not count)"
            )
            hint = (
                ""
                if tier_of(entry) != SELF_REPORTED or tier_of(other) != SELF_REPORTED
                else "; submit it with --reproduce or --evaluate to move it up a tier"
            )
            raise LeaderboardError(
                f"{where} is already on the leaderboard as {other['name']!r} (id "
                f"{other['id']}, {tier_of(other)}, submitted {other['submitted']}): "
                f"{what}; a result is listed once{hint}"
            )
        entries.append(entry)
        return None, True

    return change


def submit(
    results: str | os.PathLike[str],
    leaderboard: str | os.PathLike[str] | None = None,
    name: str | None = None,
    manifest: Manifest | str | None = None,
    dry_run: bool = False,
    submitted: str | None = None,
    reproduce: bool = False,
    checkpoint: str | None = None,
    evaluate: bool = False,
    isolate: str = "auto",
    say: Any = None,
) -> SubmitOutcome:
    """Check ``results`` (steps 1-7) and add it to the board at ``leaderboard``.

    Args:
        results: The results file.
        leaderboard: The writable board (default ``$AGL_BENCH_HOME/leaderboard.json``, created
            from the packaged board on the first successful submission).
        name: Display name (default: the agent's name).
        manifest: The manifest the run used (default: resolved by ``dataset.manifest_id``).
        dry_run: Check only; write nothing.
        submitted: Submission time (default: now, UTC).
        reproduce: Re-run the agent first (step 6); the entry enters the ``reproduced`` tier,
            or the submission is refused when a record differs. Without it the entry is
            ``self-reported``.
        checkpoint: With ``reproduce``: the checkpoint folder to load (default: the recorded one).
        evaluate: Evaluate the agent here first; the entry enters the ``evaluated`` tier, or the
            submission is refused when a check fails (:mod:`agl_bench.leaderboard.evaluated`).
        isolate: With ``evaluate``: the sandbox (``auto``, ``bwrap`` or ``unshare``).
        say: With ``evaluate``: a callable that receives progress lines.
    """
    if name is not None:
        check_name(name)
    board_path = board_for_writing(leaderboard)
    board = read_board(board_path) if board_path.exists() else packaged_board()
    where = str(results)
    doc = read_json(results, "results file", LeaderboardError, results_limits())
    entry = verify_results(
        doc, board, manifest, name, where, submitted, reproduce, checkpoint, evaluate, isolate, say
    )
    change = _add(entry, where)
    if dry_run:
        upgraded = change(board)[0]  # the duplicate check, on a copy that is never written
        written = False
    else:
        upgraded = update_board(board_path, change)
        board = read_board(board_path)
        written = True
    final = upgraded if upgraded is not None else entry
    rank, of = rank_of(board["entries"], final["id"])
    note = privilege_note(final)
    return SubmitOutcome(
        final, board_path, rank, of, written, (note,) if note else (), upgraded is not None
    )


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
        from agl_bench.data.datasets import resolve_manifest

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
