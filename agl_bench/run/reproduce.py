"""``agl-bench reproduce``: run the agent of a results file again and compare every record.

A results file records what a re-run needs (see :mod:`agl_bench.run.agent_record`): the agent's
registry name, origin, package and constructor arguments, the checkpoint's sha256 for learned
agents, and, in ``dataset`` and ``protocol``, the manifest hash, split, budget, distances, goal
modality, trials, seeds and evaluator. :func:`reproduce`

1. loads the manifest (by ``dataset.manifest_id``, or the one given) and checks its sha256;
2. checks that the agent is installed here from the same origin and package version, and that
   the checkpoint it loads has the recorded sha256 (the message names the value that differs and
   what to install or pass);
3. re-runs the agent with :func:`agl_bench.run.runner.run_agent` under the recorded protocol;
4. compares every per-episode record, every key, in the order ``(trial, episode_id)``.

The comparison is exact (JSON values, so ``true`` is not ``1``). It proves that this code and
this agent produce these records; it needs a deterministic evaluator, not a particular one.

When records differ, the report also says how many episode outcomes and paths agree, whether the
file's mean SR lies inside the re-run's 95 % interval (then the verdict is "consistent,
not identical", exit status 3 of ``agl-bench reproduce``), and where the two runs' floats came
from different kernels, thread counts or torch versions (``provenance.numerics``): what honest
runs of a learned agent do on another machine (docs/protocol.md, "Reproducibility").
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from agl_bench._version import __version__
from agl_bench.core.errors import AglError, ResultsError
from agl_bench.data.io import canonical_json
from agl_bench.data.manifest import Manifest
from agl_bench.run.agent_record import (
    BUILT_IN,
    CHECKPOINT_FILES,
    DISTRIBUTION,
    checkpoint_sha256,
    loaded_checkpoint,
    normalise_distribution,
    package_of,
)
from agl_bench.run.evaluate import PUBLIC_SALT
from agl_bench.run.spec import check_salt

#: Keys of the ``agent`` block that a re-run needs.
NEEDED = ("origin", "package", "kwargs")
_SHOW = 160


def _short(value: Any) -> str:
    text = canonical_json(value) if _is_json(value) else repr(value)
    return text if len(text) <= _SHOW else text[: _SHOW - 3] + "..."


def _is_json(value: Any) -> bool:
    try:
        canonical_json(value)
    except (TypeError, ValueError):
        return False
    return True


@dataclass(frozen=True)
class Difference:
    """The first place where the re-run differs from the results file.

    Attributes:
        episode_id: The episode.
        trial: The trial.
        key: The record's key that differs; None when the whole record is on one side only.
        stated: The results file's value (None when absent).
        rerun: The re-run's value (None when absent).
        reason: What differs, in words.
    """

    episode_id: str
    trial: int
    key: str | None
    stated: Any
    rerun: Any
    reason: str

    def __str__(self) -> str:
        return f"episode {self.episode_id!r}, trial {self.trial}: {self.reason}"


@dataclass(frozen=True)
class ReproduceReport:
    """What a re-run showed.

    Attributes:
        agent: The agent's registry name.
        n_records: Records in the results file.
        n_rerun: Records of the re-run.
        n_differing: Records (episode and trial) that differ or are on one side only.
        difference: The first difference in ``(trial, episode_id)`` order; None when identical.
        notes: Things worth knowing that do not decide the outcome (e.g. another agl-bench).
        rerun: The re-run's results document.
        n_same_outcome: Records (in both) whose success is the same.
        n_same_path: Records (in both) whose path is the same.
        stated_sr: The results file's mean SR (``metrics.sr``).
        rerun_sr: The re-run's.
        rerun_interval: The re-run's 95 % interval of the mean SR (``sr_ci_low``,
            ``sr_ci_high``), or None: computed here, so a results file cannot widen it.
        numerics: What the floats depended on, where the run and the re-run differ:
            ``{key: (the run's, the re-run's)}`` from ``provenance.numerics``.
        same_episodes: Both sides hold the same ``(trial, episode_id)`` records, once each.
        float_agent: The agent is a learned one (it loads a checkpoint): its records may depend
            on kernels and thread counts; an agent that does not is expected to give identical
            records on every machine, so a difference is never "consistent" for it.
        edited: With identical records, the first value of the file's ``metrics``,
            ``reference`` or recomputable ``protocol`` that is not what those records give
            (``(key, stated, recomputed)``); None when every one agrees.
    """

    agent: str
    n_records: int
    n_rerun: int
    n_differing: int
    difference: Difference | None
    notes: tuple[str, ...] = ()
    rerun: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    n_same_outcome: int = 0
    n_same_path: int = 0
    stated_sr: float | None = None
    rerun_sr: float | None = None
    rerun_interval: tuple[float, float] | None = None
    numerics: dict[str, tuple[Any, Any]] = field(default_factory=dict)
    same_episodes: bool = False
    float_agent: bool = False
    edited: tuple[str, Any, Any] | None = None

    @property
    def ok(self) -> bool:
        """True when every record of the re-run is identical to the results file's, and so is
        every number the file derives from them."""
        return self.difference is None and self.edited is None

    @property
    def consistent(self) -> bool:
        """Not identical, but the same episodes, and the results file's mean SR inside the
        re-run's interval: what honest runs of a learned agent give on another machine, thread
        count or kernel level (docs/protocol.md, "Reproducibility")."""
        if self.difference is None or not self.same_episodes or not self.float_agent:
            return False
        if not self.numerics:
            return False
        if self.rerun_interval is None or self.stated_sr is None:
            return False
        low, high = self.rerun_interval
        return low <= self.stated_sr <= high

    def summary(self) -> str:
        if self.ok:
            return f"reproduced: {self.n_records} records identical"
        if self.difference is None and self.edited is not None:
            key, stated, here = self.edited
            return (
                f"not reproduced: the {self.n_records} records are identical, but the file's "
                f"{key} is {_short(stated)} where they give {_short(here)}: the file was edited "
                f"after the run"
            )
        total = max(self.n_records, self.n_rerun)
        where = (
            "; the floats here differ from the run's in "
            + ", ".join(f"{k} ({a} there, {b} here)" for k, a, b in self._numerics_rows())
            if self.numerics
            else ""
        )
        if self.consistent:
            assert self.rerun_interval is not None and self.stated_sr is not None
            low, high = self.rerun_interval
            return (
                f"consistent, not identical: SR {self.stated_sr:.4f} stated, inside the re-run's "
                f"95% interval [{low:.4f}, {high:.4f}] (SR {self.rerun_sr:.4f} here); "
                f"{self.n_same_outcome} of {total} episode outcomes and {self.n_same_path} paths "
                f"identical{where}; first difference: {self.difference}"
            )
        return (
            f"not reproduced: {self.n_differing} of {total} records differ "
            f"({self.n_same_outcome} outcomes identical){where}; first difference: "
            f"{self.difference}"
        )

    def _numerics_rows(self) -> list[tuple[str, Any, Any]]:
        return [(k, a, b) for k, (a, b) in sorted(self.numerics.items())]


# -- the checks before the re-run -----------------------------------------------------------------
def _field(doc: dict[str, Any], block: str, where: str) -> dict[str, Any]:
    value = doc.get(block)
    if not isinstance(value, dict):
        raise ResultsError(f"{where} has no {block!r} object; it is not an agl-bench results file")
    return value


def resolve_manifest_for(
    doc: dict[str, Any], manifest: Manifest | str | None, where: str = "results file"
) -> Manifest:
    """The manifest of a results file (``dataset.manifest_id`` unless given), its sha256 checked."""
    dataset = _field(doc, "dataset", where)
    if isinstance(manifest, Manifest):
        m = manifest
    else:
        from agl_bench.data.datasets import resolve_manifest

        spec = manifest or dataset.get("manifest_id")
        if not isinstance(spec, str):
            raise ResultsError(f"{where} has no dataset.manifest_id; pass --manifest PATH")
        m = resolve_manifest(spec, quiet=True)
    sha = dataset.get("manifest_sha256")
    if m.sha256 != sha:
        raise AglError(
            f"{where} was made on manifest {str(sha)[:12]} (dataset.manifest_sha256), but "
            f"{m.path} has sha256 {m.sha256[:12]}; pass --manifest PATH with the manifest the "
            f"run used"
        )
    return m


def check_installed(
    agent: dict[str, Any], where: str = "results file"
) -> tuple[str, dict[str, Any]]:
    """The registry name and constructor arguments of the recorded agent, after checking that it
    is installed here from the same origin and package version."""
    from agl_bench.agent_api.registry import AGENTS, load_plugins

    name = agent.get("registry_name") or agent.get("name")
    if not isinstance(name, str):
        raise ResultsError(f"{where} has no agent.name")
    missing = [key for key in NEEDED if key not in agent]
    if missing:
        raise ResultsError(
            f"{where}: agent.{missing[0]} is missing, so the run cannot be repeated (the file was "
            f"written before agl-bench recorded {', '.join(NEEDED)}); run it again with "
            f"`agl-bench run --agent {name}` and reproduce that file"
        )
    origin, package, kwargs = agent["origin"], agent["package"], agent["kwargs"]
    if origin is None:
        raise ResultsError(
            f"{where}: agent.origin is null: agent {name!r} was an object passed to run_agent, "
            f"not built from the agent registry, so it cannot be re-run by name; run it with "
            f"`agl-bench run --agent NAME` (a built-in or an installed plug-in)"
        )
    if not isinstance(kwargs, dict):
        raise ResultsError(
            f"{where}: agent.kwargs is {kwargs!r}: the constructor arguments were not JSON, so "
            f"the agent cannot be built again; pass JSON arguments (e.g. a checkpoint path)"
        )
    if not isinstance(package, dict) or not isinstance(package.get("name"), str):
        raise ResultsError(f"{where}: agent.package={package!r} is not {{name, version}}")
    stated_version = package.get("version")
    install = f"pip install '{package['name']}=={stated_version}'"
    load_plugins()
    if name not in AGENTS:
        if origin == BUILT_IN and stated_version == __version__:
            from agl_bench.core.errors import closest

            built_in = [e.name for e in AGENTS.entries() if e.origin == BUILT_IN]
            raise AglError(
                f"{where}: agent.name {name!r} is no built-in agent of {package['name']} "
                f"{stated_version}, the version installed here, so the file cannot have come "
                f"from it as it is (was the name edited?).{closest(name, built_in)} The built-in "
                f"agents: {', '.join(sorted(built_in))}"
            )
        if origin == BUILT_IN:
            raise AglError(
                f"{where}: agent {name!r} is a built-in agent of {package['name']} "
                f"{stated_version}, but not of the agl-bench {__version__} installed here; "
                f"{install}"
            )
        raise AglError(
            f"{where}: agent {name!r} comes from the distribution {origin!r} "
            f"(agent.origin), which is not installed here; {install}"
        )
    here_origin = AGENTS.entry(name).origin
    if normalise_distribution(here_origin) != normalise_distribution(str(origin)):
        raise AglError(
            f"{where}: agent.origin={origin!r}, but agent {name!r} here comes from "
            f"{here_origin!r}; {install} (and uninstall the other)"
        )
    here = package_of(here_origin)
    assert here is not None
    if normalise_distribution(str(here["name"])) != normalise_distribution(package["name"]):
        raise AglError(
            f"{where}: agent.package.name={package['name']!r}, but agent {name!r} is provided "
            f"by {here['name']!r} here; {install}"
        )
    if here["version"] != stated_version:
        raise AglError(
            f"{where}: agent.package.version={stated_version!r}, but {here['name']} "
            f"{here['version']} is installed here; install the version the run used: {install}"
        )
    return name, kwargs


def recorded_agent(
    agent: dict[str, Any], checkpoint: str | None = None, where: str = "results file"
) -> tuple[str, dict[str, Any]]:
    """:func:`check_installed`, with ``checkpoint`` (a folder to load instead of the recorded
    one) put under the argument that names what the agent loads."""
    from agl_bench.agent_api.registry import AGENTS

    name, kwargs = check_installed(agent, where)
    if checkpoint is not None:
        argument = getattr(AGENTS.get(name), "checkpoint_argument", "checkpoint")
        kwargs = {**kwargs, argument: str(checkpoint)}
    return name, kwargs


def check_checkpoint(agent_doc: dict[str, Any], agent: Any, where: str = "results file") -> None:
    """The checkpoint the rebuilt agent loaded has the recorded sha256 (learned agents)."""
    learned, folder = loaded_checkpoint(agent)
    stated = agent_doc.get("checkpoint_sha256")
    if not learned:
        if stated is not None:
            raise AglError(
                f"{where} records agent.checkpoint_sha256, but agent {agent.name!r} as built here "
                f"loads no checkpoint; install the agent version the run used"
            )
        return
    if folder is None:
        raise AglError(f"agent {agent.name!r} was built with an in-memory model; nothing to check")
    if not isinstance(stated, dict):
        raise ResultsError(
            f"{where}: agent.checkpoint_sha256 is {stated!r}: the run used an in-memory model or "
            f"an agl-bench that did not hash checkpoints, so its weights cannot be checked; run "
            f"it again with `agl-bench run --agent {agent.name} --checkpoint DIR`"
        )
    here = checkpoint_sha256(folder)
    for name in CHECKPOINT_FILES:
        if here[name] != stated.get(name):
            raise AglError(
                f"{where}: agent.checkpoint_sha256[{name!r}]={str(stated.get(name))[:12]}..., but "
                f"{folder / name} has sha256 {here[name][:12]}...: not the checkpoint the run "
                f"loaded; pass --checkpoint DIR with that checkpoint (the run's "
                f"agent.kwargs={agent_doc.get('kwargs')!r})"
            )


def _protocol(doc: dict[str, Any], where: str) -> dict[str, Any]:
    protocol = _field(doc, "protocol", where)
    dataset = _field(doc, "dataset", where)
    seeds = protocol.get("seeds")
    trials = protocol.get("trials")
    if not isinstance(trials, int) or not isinstance(seeds, list) or len(seeds) != trials:
        raise ResultsError(f"{where}: protocol.trials and protocol.seeds do not match")
    if not seeds or seeds != [seeds[0] + t for t in range(trials)]:
        raise ResultsError(
            f"{where}: protocol.seeds={seeds} are not consecutive; `agl-bench run --seed S` "
            f"runs trial t with seed S + t, so these records did not come from one run"
        )
    return {
        "split": dataset.get("split"),
        "budget": protocol.get("budget"),
        "distances": protocol.get("distances"),
        "modality": protocol.get("modality"),
        "trials": trials,
        "seed": seeds[0],
        "mode": protocol.get("evaluator", "auto"),
        # The recorded salt (absent: a run from before salts, whose seeds were public).
        "salt": _salt(protocol, where),
    }


def _salt(protocol: dict[str, Any], where: str) -> str:
    try:
        return check_salt(protocol.get("salt", PUBLIC_SALT))
    except AglError as exc:
        raise ResultsError(f"{where}: protocol.salt: {exc}") from None


# -- the comparison -------------------------------------------------------------------------------
def _keyed(records: Sequence[Any], side: str) -> tuple[dict[tuple[int, str], dict[str, Any]], Any]:
    """Records by ``(trial, episode_id)``, and the first key that appears twice (or None)."""
    out: dict[tuple[int, str], dict[str, Any]] = {}
    twice = None
    for i, rec in enumerate(records):
        if not isinstance(rec, dict):
            raise ResultsError(f"{side} episodes[{i}] is not an object")
        trial, eid = rec.get("trial"), rec.get("episode_id")
        if not isinstance(trial, int) or isinstance(trial, bool) or not isinstance(eid, str):
            raise ResultsError(
                f"{side} episodes[{i}] has no integer trial and string episode_id "
                f"(trial={trial!r}, episode_id={eid!r})"
            )
        if (trial, eid) in out and twice is None:
            twice = (trial, eid)
        out[(trial, eid)] = rec
    return out, twice


def _record_difference(
    key: tuple[int, str], stated: dict[str, Any] | None, rerun: dict[str, Any] | None
) -> Difference | None:
    trial, eid = key
    if stated is None:
        reason = "the re-run has this record; the results file does not"
        return Difference(eid, trial, None, None, rerun, reason)
    if rerun is None:
        reason = "the results file has this record; the re-run does not"
        return Difference(eid, trial, None, stated, None, reason)
    keys = list(rerun) + [k for k in stated if k not in rerun]
    for k in keys:
        if k not in stated:
            return Difference(
                eid, trial, k, None, rerun[k], f"key {k!r} is missing from the results file"
            )
        if k not in rerun:
            return Difference(
                eid, trial, k, stated[k], None, f"key {k!r} is in the results file, not the re-run"
            )
        if canonical_json(stated[k]) != canonical_json(rerun[k]):
            return Difference(
                eid,
                trial,
                k,
                stated[k],
                rerun[k],
                f"{k}: the results file states {_short(stated[k])}, the re-run gives "
                f"{_short(rerun[k])}",
            )
    return None


Keyed = tuple[dict[tuple[int, str], dict[str, Any]], Any]


def _both_keyed(stated: Sequence[Any], rerun: Sequence[Any]) -> tuple[Keyed, Keyed]:
    """Both sides' records by ``(trial, episode_id)`` (the re-run's as JSON values)."""
    return (
        _keyed(stated, "the results file's"),
        _keyed(json.loads(canonical_json(list(rerun))), "the re-run's"),
    )


def agreement(stated: Sequence[Any], rerun: Sequence[Any]) -> tuple[int, int, bool]:
    """``(same success, same path, same episodes)``: records of both sides, matched by
    ``(trial, episode_id)``, that agree on the outcome and on the whole path, and whether both
    sides hold the same records once each."""
    return _agreement(*_both_keyed(stated, rerun), len(stated), len(rerun))


def _agreement(left: Keyed, right: Keyed, n_stated: int, n_rerun: int) -> tuple[int, int, bool]:
    (mine, twice), (theirs, again) = left, right
    both = set(mine) & set(theirs)
    outcome = sum(mine[k].get("success") == theirs[k].get("success") for k in both)
    path = sum(
        canonical_json(mine[k].get("path")) == canonical_json(theirs[k].get("path")) for k in both
    )
    same = set(mine) == set(theirs) and twice is None and again is None
    return outcome, path, same and n_stated == n_rerun


def _flatten(block: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(block, dict):
        return {}
    out: dict[str, Any] = {}
    for k, v in block.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def numerics_differences(stated: Any, here: Any) -> dict[str, tuple[Any, Any]]:
    """The keys of two ``provenance.numerics`` blocks whose values differ (nested keys dotted);
    empty when the results file records none (written before agl-bench recorded them)."""
    if not isinstance(stated, dict):
        return {}
    a, b = _flatten(stated), _flatten(here)
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def _sr_and_interval(doc: dict[str, Any]) -> tuple[float | None, tuple[float, float] | None]:
    metrics = doc.get("metrics")
    if not isinstance(metrics, dict):
        return None, None
    sr, low, high = metrics.get("sr"), metrics.get("sr_ci_low"), metrics.get("sr_ci_high")
    number = (int, float)
    if not isinstance(sr, number) or isinstance(sr, bool):
        return None, None
    if isinstance(low, number) and isinstance(high, number) and low <= high:
        return float(sr), (float(low), float(high))
    return float(sr), None


def compare_records(stated: Sequence[Any], rerun: Sequence[Any]) -> tuple[Difference | None, int]:
    """``(first difference, records that differ)``, in ``(trial, episode_id)`` order."""
    return _compare(*_both_keyed(stated, rerun), len(stated))


def _compare(left: Keyed, right: Keyed, n_stated: int) -> tuple[Difference | None, int]:
    (mine, twice), (theirs, _) = left, right
    if twice is not None:
        trial, eid = twice
        first = Difference(eid, trial, None, None, None, "the results file holds it twice")
        return first, max(1, n_stated - len(mine))
    found: Difference | None = None
    count = 0
    for key in sorted(set(mine) | set(theirs)):
        diff = _record_difference(key, mine.get(key), theirs.get(key))
        if diff is not None:
            count += 1
            found = found or diff
    return found, count


# -- the whole ------------------------------------------------------------------------------------
def reproduce(
    doc: dict[str, Any],
    manifest: Manifest | str | None = None,
    *,
    checkpoint: str | None = None,
    progress: bool = False,
    where: str = "results file",
) -> ReproduceReport:
    """Re-run the agent of a results document and compare every per-episode record.

    Args:
        doc: The parsed results file.
        manifest: The manifest the run used (loaded, a path or an id); default
            ``dataset.manifest_id``.
        checkpoint: A checkpoint folder to load instead of ``agent.kwargs.checkpoint`` (e.g. the
            same checkpoint downloaded elsewhere); its sha256 must still match.
        progress: Show a progress bar.
        where: How messages name the file.

    Raises:
        AglError: When the run cannot be repeated here: another manifest, the agent or its
            package version not installed, another checkpoint. The message says which value
            differs and what to install.
    """
    from agl_bench.agent_api.registry import AGENTS, make_agent
    from agl_bench.run.runner import run_agent

    if not isinstance(doc, dict):
        raise ResultsError(f"{where} must hold a JSON object (an agl-bench results file)")
    agent_doc = _field(doc, "agent", where)
    records = doc.get("episodes")
    if not isinstance(records, list):
        raise ResultsError(f"{where} has no 'episodes' list")
    m = resolve_manifest_for(doc, manifest, where)
    name, kwargs = recorded_agent(agent_doc, checkpoint, where)
    target = AGENTS.get(name)
    settings = _protocol(doc, where)
    check_recorded = getattr(target, "check_recorded", None)
    if callable(check_recorded):  # files the agent would load, checked before it opens them
        check_recorded(agent_doc, kwargs, where)
    agent = make_agent(name, **kwargs)
    check_checkpoint(agent_doc, agent, where)
    rerun = run_agent(agent, m, progress=progress, agent_kwargs=kwargs, **settings)
    left, right = _both_keyed(records, rerun["episodes"])
    difference, n_differing = _compare(left, right, len(records))
    same_outcome, same_path, same_episodes = _agreement(
        left, right, len(records), len(rerun["episodes"])
    )
    stated_sr, _ = _sr_and_interval(doc)
    rerun_sr, interval = _sr_and_interval(dict(rerun))
    edited = _edited(doc, dict(rerun)) if difference is None else None
    notes: list[str] = []
    prov = doc.get("provenance") if isinstance(doc.get("provenance"), dict) else {}
    stated_version = (prov or {}).get("agl_bench_version")
    if agent_doc.get("origin") != BUILT_IN and stated_version not in (None, __version__):
        notes.append(f"the run used {DISTRIBUTION} {stated_version}; the re-run used {__version__}")
    return ReproduceReport(
        agent=name,
        n_records=len(records),
        n_rerun=len(rerun["episodes"]),
        n_differing=n_differing,
        difference=difference,
        notes=tuple(notes),
        rerun=dict(rerun),
        n_same_outcome=same_outcome,
        n_same_path=same_path,
        stated_sr=stated_sr,
        rerun_sr=rerun_sr,
        rerun_interval=interval,
        same_episodes=same_episodes,
        float_agent=loaded_checkpoint(agent)[0] or hasattr(agent, "policy"),
        numerics=numerics_differences(
            (prov or {}).get("numerics"), (rerun.get("provenance") or {}).get("numerics")
        ),
        edited=edited,
    )


#: Protocol keys a re-run recomputes (the salt and seeds are passed back; isolation may differ).
_PROTOCOL_KEYS = ("budget", "distances", "modality", "trials", "seeds", "track", "grid")


def _edited(doc: dict[str, Any], rerun: dict[str, Any]) -> tuple[str, Any, Any] | None:
    """The first value that the results file states in ``metrics``, ``reference`` or the
    recomputable part of ``protocol`` and that differs from the re-run's (keys that only one
    side has are left out: another agl-bench version may write more or fewer)."""
    for block in ("metrics", "reference", "protocol"):
        stated, here = doc.get(block), rerun.get(block)
        if block == "protocol":
            stated = {k: v for k, v in (stated or {}).items() if k in _PROTOCOL_KEYS}
            here = {k: v for k, v in (here or {}).items() if k in _PROTOCOL_KEYS}
        if stated is not None and not isinstance(stated, dict):
            return block, stated, here
        left, right = _flatten(stated), _flatten(here)
        for key in sorted(set(left) & set(right)):
            if left[key] != right[key]:
                return f"{block}.{key}", left[key], right[key]
    return None
