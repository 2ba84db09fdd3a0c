"""The results file (schema v1): what a run wrote, enough to re-score and verify it.

Top-level keys (``ResultsDoc``):

* ``schema_version``: 1.
* ``agent``: ``name``, ``privileged``, ``stochastic``, ``config``, and what a re-run needs:
  ``origin``, ``package``, ``kwargs``, ``checkpoint_sha256`` (:mod:`agl_bench.run.agent_record`).
* ``dataset``: ``name``, ``version``, ``manifest_id``, ``manifest_sha256``, ``split``.
* ``protocol``: ``track`` {``name``, ``version``} (a file without it is a paper-track run),
  ``grid`` (rows, cols), ``budget``, ``distances``, ``modality``, ``trials``, ``seeds``,
  ``salt``, ``evaluator``, ``vectors``, ``isolation``, ``protocol_version``.
* ``metrics``: see :func:`agl_bench.score.scoring.score`: ``per_distance`` {"<C>": {``sr``, ``n``,
  ``ci_low``, ``ci_high``, ``spl``, ...}}, ``sr`` (the track's aggregation: the mean over C, or
  pooled with ``aggregation`` = ``pooled`` and ``per_bin``), per-trial numbers.
* ``reference``: the exact random-walk SR and blind optimum for this grid, budget and track
  (:func:`agl_bench.score.reference.reference_section`).
* ``episodes``: one :class:`EpisodeRecord` per episode and trial.
* ``provenance``: package version, git commit when known, python / numpy / gymnasium / torch
  versions, platform, ``numerics`` (processor, numpy SIMD level, torch threads and kernel level,
  kernel-overriding variables: what a learned agent's floats depend on), command, seeds, start
  time, duration.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any, TypedDict

from agl_bench._version import __version__
from agl_bench.core.errors import ResultsError
from agl_bench.data.io import JsonLimits, atomic_write_text, canonical_json, read_json, sha256_bytes

RESULTS_SCHEMA_VERSION = 1
REQUIRED = ("schema_version", "agent", "dataset", "protocol", "metrics", "episodes", "provenance")
#: The largest results file read (documented in docs/leaderboard.md, "Limits").
RESULTS_MAX_BYTES = 128 << 20
#: Nesting, string, key and integer bounds of a results file.
RESULTS_DEPTH, RESULTS_STRING, RESULTS_KEY = 32, 4096, 256
#: The longest ``provenance.command`` a run records (longer commands are cut, marked "...").
COMMAND_MAX = 1000
#: The keys of an episode record that make up a result (the rest is commentary).
RECORD_KEYS = (
    "episode_id",
    "area_id",
    "distance",
    "start",
    "goal",
    "success",
    "steps",
    "path",
    "final_distance",
    "trial",
)
#: The integer-valued keys of an episode record (``10.0`` there means 10).
RECORD_INTEGERS = ("distance", "start", "goal", "steps", "path", "final_distance", "trial")


def results_limits() -> JsonLimits:
    """The bounds every results file read by agl-bench keeps within."""
    return JsonLimits(RESULTS_MAX_BYTES, RESULTS_DEPTH, RESULTS_STRING, RESULTS_KEY)


class EpisodeRecord(TypedDict):
    """One episode of one trial, as the evaluator writes it and results files hold it (the
    keys of :data:`RECORD_KEYS`; a typed dict, so the evaluator builds hundreds of thousands a
    second as plain dicts and type checkers still see every key)."""

    episode_id: str
    area_id: str
    distance: int
    start: list[int]  # [row, col]
    goal: list[int]  # [row, col]
    success: bool
    steps: int
    path: list[int]  # cell indices visited, the start first
    final_distance: int  # Manhattan distance to the goal at the end
    trial: int


class ResultsDoc(TypedDict):
    schema_version: int
    agent: dict[str, Any]  # name, privileged, stochastic, config, origin, package, kwargs
    dataset: dict[str, Any]  # name, version, manifest_id, manifest_sha256, split
    protocol: dict[str, Any]  # track, grid, budget, distances, modality, trials, seeds, salt
    metrics: dict[str, Any]  # per_distance, sr, spl, trials, trial_sr_mean, trial_sr_std
    reference: dict[str, Any]  # exact random walk and blind optimum, these episodes' blind
    episodes: list[EpisodeRecord]  # one record per episode and trial
    provenance: dict[str, Any]  # versions, git commit, command, start time, duration


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def git_commit() -> str | None:
    """The commit of the agl-bench source tree, when it is a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None


#: Environment variables that change which kernels compute a float (recorded when set).
KERNEL_VARIABLES = (
    "NPY_DISABLE_CPU_FEATURES",
    "NPY_ENABLE_CPU_FEATURES",
    "ATEN_CPU_CAPABILITY",
    "ONEDNN_MAX_CPU_ISA",
    "OPENBLAS_CORETYPE",
    "OMP_NUM_THREADS",
)


def _cpu_model() -> str | None:
    """The processor's model name (Linux ``/proc/cpuinfo``; else ``platform.processor()``)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as handle:
            for line in handle:
                if line.lower().startswith(("model name", "hardware", "cpu model")):
                    return line.split(":", 1)[1].strip()[:200] or None
    except OSError:
        pass
    return platform.processor()[:200] or None


def numerics() -> dict[str, Any]:
    """What a learned agent's floats depend on besides its inputs (docs/protocol.md,
    "Reproducibility"): the processor, numpy's SIMD level, torch's version, thread count and
    kernel level (only when torch is already imported: a numpy agent's run stays light), and
    the variables that override them."""
    out: dict[str, Any] = {"machine": platform.machine(), "cpu": _cpu_model(), "numpy_simd": None}
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features

        on = [
            k for k in ("X86_V2", "X86_V3", "X86_V4", "ASIMD", "ASIMDHP", "SVE") if features.get(k)
        ]
        out["numpy_simd"] = on[-1] if on else "baseline"
    except ImportError:  # pragma: no cover - another numpy layout
        pass
    torch = sys.modules.get("torch")
    if torch is not None:
        with contextlib.suppress(AttributeError, RuntimeError):  # a torch without these
            out["torch"] = {
                "version": str(torch.__version__),
                "threads": int(torch.get_num_threads()),
                "cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
            }
    env = {k: os.environ[k] for k in KERNEL_VARIABLES if k in os.environ}
    if env:
        out["environment"] = env
    return out


def provenance(started: str, duration_s: float, seeds: list[int]) -> dict[str, Any]:
    return {
        "agl_bench_version": __version__,
        "git_commit": git_commit(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "gymnasium": _version("gymnasium"),
        "torch": _version("torch"),
        "platform": platform.platform(),
        "numerics": numerics(),
        "command": _command(),
        "seeds": seeds,
        "started": started,
        "duration_s": round(duration_s, 3),
    }


def _command() -> str:
    command = " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv))
    return command if len(command) <= COMMAND_MAX else command[: COMMAND_MAX - 3] + "..."


def _hash_of(parts: dict[str, Any]) -> str:
    try:
        return sha256_bytes(canonical_json(parts).encode("utf-8"))
    except (ValueError, TypeError, RecursionError):
        pass
    for key, value in parts.items():  # name the part that cannot be hashed
        try:
            canonical_json(value)
        except (ValueError, TypeError, RecursionError) as exc:
            raise ResultsError(
                f"the results' {key} cannot be hashed ({type(exc).__name__}: {str(exc)[:200]}); "
                f"results hold JSON values with finite numbers only: fix {key} or re-run "
                f"`agl-bench run`"
            ) from None
    raise ResultsError("the results cannot be hashed; re-run `agl-bench run`")  # pragma: no cover


def results_hash(doc: dict[str, Any]) -> str:
    """Hash of what a result claims (agent, dataset, protocol, episodes), not of when it ran."""
    return _hash_of({k: doc[k] for k in ("agent", "dataset", "protocol", "episodes") if k in doc})


def integral(value: Any) -> Any:
    """``value`` with every integral float (``10.0``) as an int, through lists and dicts."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, list):
        return [integral(v) for v in value]
    if isinstance(value, dict):
        return {k: integral(v) for k, v in value.items()}
    return value


def canonical_record(record: dict[str, Any]) -> dict[str, Any]:
    """An episode record with its integer-valued keys as ints (the other keys as they are)."""
    return {k: integral(v) if k in RECORD_INTEGERS else v for k, v in record.items()}


def canonical_records(doc: dict[str, Any]) -> dict[str, Any]:
    """What makes two results files the same result: the dataset version and split, the
    protocol (track, grid, budget, distances, goal modality, trials) and the per-episode records
    (the keys of :data:`RECORD_KEYS` only, integers as ints, sorted by trial and episode id).

    Left out: the agent's name and settings, the seeds, the order of the records, extra record
    keys, stated metrics and provenance: two files that differ only there hold the same episodes.
    """
    protocol, dataset = doc["protocol"], doc["dataset"]
    records = [{k: integral(rec.get(k)) for k in RECORD_KEYS} for rec in doc["episodes"]]
    try:
        records.sort(key=lambda r: (r["trial"], str(r["episode_id"])))
    except TypeError as exc:
        raise ResultsError(f"the results' episodes cannot be ordered ({exc})") from None
    return {
        "dataset": {k: dataset.get(k) for k in ("manifest_sha256", "split")},
        "protocol": {
            "track": protocol.get("track") or {"name": "paper", "version": 1},
            "grid": integral(protocol.get("grid")),
            "budget": integral(protocol.get("budget")),
            "distances": sorted(integral(protocol.get("distances") or [])),
            "modality": protocol.get("modality"),
            "trials": integral(protocol.get("trials")),
        },
        "episodes": records,
    }


def records_hash(doc: dict[str, Any]) -> str:
    """The hash of :func:`canonical_records`: what the leaderboard's duplicate check compares."""
    return _hash_of(canonical_records(doc))


def results_json(doc: ResultsDoc | dict[str, Any]) -> str:
    """The text of a results file: one top-level key per line, the small sections indented one
    space per level, and each episode record on a line of its own.

    Every episode record goes through the C JSON encoder (``json.dumps(..., indent=1)`` of the
    whole document would run the pure-Python encoder over hundreds of thousands of records);
    the sections whose size does not grow with the episodes keep ``indent=1``. The text parses to
    the same document, so :func:`results_hash` and every reader are unaffected by the layout.
    """
    small = json.JSONEncoder(indent=1, ensure_ascii=False, allow_nan=False)
    line = json.JSONEncoder(ensure_ascii=False, allow_nan=False, separators=(", ", ": "))
    parts = []
    for key, value in doc.items():
        name = line.encode(str(key))
        if key == "episodes" and isinstance(value, list) and value:
            records = ",\n  ".join(map(line.encode, value))
            parts.append(f" {name}: [\n  {records}\n ]")
        else:
            parts.append(f" {name}: " + small.encode(value).replace("\n", "\n "))
    return "{\n" + ",\n".join(parts) + "\n}\n"


def write_results(path: str | os.PathLike[str], doc: ResultsDoc | dict[str, Any]) -> None:
    """Write :func:`results_json` atomically (temp file, then rename)."""
    atomic_write_text(path, results_json(doc))


def load_results(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a results file and check its schema version and top-level keys."""
    doc = read_json(path, "results file", ResultsError, results_limits())
    return check_results_doc(doc, str(path))


def check_results_doc(doc: Any, where: str) -> dict[str, Any]:
    """``doc`` if it is a results document this agl-bench reads (a JSON object of schema
    :data:`RESULTS_SCHEMA_VERSION` with every top-level key and well-formed blocks), else a
    :class:`ResultsError` naming ``where``, the key and the fix."""
    if not isinstance(doc, dict):
        raise ResultsError(f"{where} must hold a JSON object (an agl-bench results file)")
    version = doc.get("schema_version")
    if version != RESULTS_SCHEMA_VERSION:
        raise ResultsError(
            f"{where} has schema_version={version!r}; this agl-bench reads results schema "
            f"{RESULTS_SCHEMA_VERSION}. Re-run `agl-bench run` with this version to regenerate it"
        )
    missing = [k for k in REQUIRED if k not in doc]
    if missing:
        raise ResultsError(f"{where} lacks the keys {missing}; it is not a complete results file")
    check_results_blocks(doc, where)
    return doc


def _bad(where: str, key: str, want: str, value: Any) -> ResultsError:
    shown = repr(value)
    shown = shown if len(shown) <= 80 else shown[:77] + "..."
    return ResultsError(
        f"{where}: {key} must be {want}, got {shown}; the file is not as `agl-bench run` "
        f"writes it (re-run the agent to regenerate it)"
    )


def _whole(where: str, key: str, value: Any, low: float, high: float) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise _bad(where, key, f"a whole number in {low:g}..{high:g}", value)
    return value


def _text(where: str, key: str, value: Any, limit: int = 500) -> str:
    if not isinstance(value, str) or not value or len(value) > limit:
        raise _bad(where, key, f"a non-empty string of at most {limit} characters", value)
    return value


def check_results_blocks(doc: dict[str, Any], where: str) -> None:
    """The types and bounds of a results document's ``agent``, ``dataset`` and ``protocol``
    blocks (every command that reads a results file goes through :func:`load_results`, so
    ``reproduce``, ``render``, ``show``, ``compare`` and ``submit`` refuse a malformed one with
    the key and the value, before they use it); the records are checked where they are read."""
    from agl_bench.core.limits import CLI_BOUNDS, MAX_GRID

    for block in ("agent", "dataset", "protocol", "metrics"):
        if not isinstance(doc[block], dict):
            raise _bad(where, block, "a JSON object", doc[block])
    if not isinstance(doc["episodes"], list):
        raise _bad(where, "episodes", "a list of per-episode records", doc["episodes"])
    agent, dataset, protocol = doc["agent"], doc["dataset"], doc["protocol"]
    _text(where, "agent.name", agent.get("name"), 200)
    if "kwargs" in agent and agent["kwargs"] is not None and not isinstance(agent["kwargs"], dict):
        raise _bad(where, "agent.kwargs", "a JSON object of constructor arguments", agent["kwargs"])
    _text(where, "dataset.manifest_id", dataset.get("manifest_id"), 200)
    _text(where, "dataset.split", dataset.get("split"), 64)
    sha = dataset.get("manifest_sha256")
    if not isinstance(sha, str) or len(sha) != 64 or any(c not in "0123456789abcdef" for c in sha):
        raise _bad(where, "dataset.manifest_sha256", "64 lower-case hex digits", sha)
    grid = protocol.get("grid")
    if not isinstance(grid, dict):
        raise _bad(where, "protocol.grid", "{rows, cols}", grid)
    for side in ("rows", "cols"):
        _whole(where, f"protocol.grid.{side}", grid.get(side), 1, MAX_GRID)
    low, high = CLI_BOUNDS["budget"]
    _whole(where, "protocol.budget", protocol.get("budget"), low, high)
    distances = protocol.get("distances")
    if not isinstance(distances, list) or not distances:
        raise _bad(where, "protocol.distances", "a non-empty list of whole numbers", distances)
    low, high = CLI_BOUNDS["distance"]
    for i, c in enumerate(distances):
        _whole(where, f"protocol.distances[{i}]", c, low, high)
    _text(where, "protocol.modality", protocol.get("modality"), 32)
    low, high = CLI_BOUNDS["trials"]
    trials = _whole(where, "protocol.trials", protocol.get("trials"), low, high)
    seeds = protocol.get("seeds")
    if not isinstance(seeds, list) or len(seeds) != trials:
        raise _bad(where, "protocol.seeds", f"a list of {trials} seeds (one per trial)", seeds)
    for i, seed in enumerate(seeds):
        _whole(where, f"protocol.seeds[{i}]", seed, -(2**63), 2**63 - 1)
    track = protocol.get("track")
    if track is not None and not isinstance(track, str | dict):
        raise _bad(where, "protocol.track", "{name, version}", track)
    salt = protocol.get("salt")
    if salt is not None and (not isinstance(salt, str) or len(salt) > 256):
        raise _bad(where, "protocol.salt", "a string (the run's secret salt)", salt)


def blind_refs_for(protocol: dict[str, Any]) -> dict[str, Any]:
    """The exact blind reference of a results file's ``protocol`` block (its track, grid, budget
    and distances), rounded as results files store it: ``sr`` per C, and for a pooled track
    (search) ``pooled`` and ``bins`` (per bin of C); for the paper track those two are None."""
    from agl_bench.core.protocol import Grid
    from agl_bench.core.tracks import track_from
    from agl_bench.score.reference import blind_reference

    track = track_from(protocol)
    grid = Grid(int(protocol["grid"]["rows"]), int(protocol["grid"]["cols"]))
    distances = tuple(int(c) for c in protocol["distances"])
    ref = blind_reference(grid, int(protocol["budget"]), distances, track=track)
    bins = ref.bin_sr(track.bin_labels(distances))  # empty on a track without bins
    return {
        "sr": {str(c): round(v, 6) for c, v in ref.sr.items()},
        "pooled": round(ref.mean, 6) if track.pooled else None,
        "bins": {k: round(v, 6) for k, v in bins.items()} if track.pooled else None,
    }


def evaluated_reference(doc: dict[str, Any]) -> dict[str, Any]:
    """The ``reference`` block of a results document, recomputed from its protocol and the
    distinct episodes of its records (:func:`agl_bench.score.reference.distinct_episodes`): the
    exact
    blind reference, the blind optimum on those episodes and ``normalized_against``."""
    from agl_bench.core.protocol import Grid
    from agl_bench.core.tracks import track_from
    from agl_bench.score.reference import distinct_episodes, reference_section

    protocol = doc["protocol"]
    grid = Grid(int(protocol["grid"]["rows"]), int(protocol["grid"]["cols"]))
    distances = tuple(int(c) for c in protocol["distances"])
    episodes = distinct_episodes(doc["episodes"])
    return reference_section(
        grid, int(protocol["budget"]), distances, episodes, track=track_from(protocol)
    )


def rescore(doc: dict[str, Any]) -> dict[str, Any]:
    """The metrics of a results document, recomputed from its per-episode records alone
    (against the larger of its protocol's exact blind reference and the blind optimum on its
    episodes, with its track's aggregation), exactly as ``agl-bench run`` computed them."""
    from agl_bench.core.tracks import track_from
    from agl_bench.score.reference import score_blind
    from agl_bench.score.scoring import score

    protocol = doc["protocol"]
    refs = score_blind(evaluated_reference(doc))
    return score(doc["episodes"], protocol["distances"], track=track_from(protocol), **refs)
