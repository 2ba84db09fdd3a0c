"""What ``show`` and ``plot`` read and compare: results files, budget-sweep files, settings.

Two runs are *comparable* when everything that decides their scores' meaning is the same: the
track, the manifest (id and sha256), the split, the grid, the budget, the goal modality and the
distance set (the blind reference depends on it). :func:`group_runs` splits runs into groups of
one *setting* each; ``show`` prints one comparison table per group and ``plot`` one panel per
group, never one axes or one table across two settings.

A budget-sweep file (``agl-bench sweep --out``) holds ``kind = "agl-bench sweep"``, the agent,
the fixed distance and one entry per budget (:func:`sweep_document`); files written before it
carried its setting hold only ``agent``, ``distance`` and ``sweep``, and are read too.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agl_bench.core.errors import AglError, ResultsError

SWEEP_KIND = "agl-bench sweep"
SWEEP_SCHEMA_VERSION = 1

RunInput = str | os.PathLike[str] | Mapping[str, Any]


def is_sweep(doc: Mapping[str, Any]) -> bool:
    """True for a budget-sweep document (``agl-bench sweep --out``)."""
    return doc.get("kind") == SWEEP_KIND or (
        "schema_version" not in doc and isinstance(doc.get("sweep"), list)
    )


def check_sweep(doc: Mapping[str, Any], where: str) -> None:
    """Raise :class:`ResultsError` naming ``where`` when a sweep document lacks what is drawn."""
    entries = doc.get("sweep")
    if not isinstance(entries, list) or not entries:
        raise ResultsError(f"{where} is a sweep file without entries; re-run `agl-bench sweep`")
    for i, entry in enumerate(entries):
        metrics = entry.get("metrics") if isinstance(entry, Mapping) else None
        if not isinstance(metrics, Mapping) or "budget" not in entry or "sr" not in metrics:
            raise ResultsError(
                f"{where}: sweep entry {i} lacks budget or metrics.sr; it is not a complete "
                f"sweep file (re-run `agl-bench sweep --out`)"
            )


def load_run_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A results file (checked by :func:`agl_bench.score.results.load_results`) or a sweep file."""
    from agl_bench.data.io import read_json
    from agl_bench.score.results import load_results

    doc = read_json(path, "results file", ResultsError)
    if isinstance(doc, dict) and is_sweep(doc):
        check_sweep(doc, str(path))
        return doc
    return load_results(path)


def load_runs(
    runs: RunInput | Sequence[RunInput], names: Sequence[str] | None = None
) -> tuple[list[dict[str, Any]], list[str]]:
    """Documents and display names of ``runs`` (paths, or results / sweep documents).

    Names are the file names of paths and ``run 1``, ``run 2``... for documents, unless given.
    """
    items: list[RunInput] = [runs] if isinstance(runs, str | os.PathLike | Mapping) else list(runs)
    if not items:
        raise AglError("nothing to compare: give at least one results or sweep file")
    docs: list[dict[str, Any]] = []
    auto: list[str] = []
    for i, item in enumerate(items):
        if isinstance(item, Mapping):
            doc = dict(item)
            if is_sweep(doc):
                check_sweep(doc, f"run {i + 1}")
            docs.append(doc)
            auto.append(f"run {i + 1}")
        else:
            docs.append(load_run_file(item))
            auto.append(str(item))
    if names is not None and len(names) != len(docs):
        raise AglError(f"{len(names)} names for {len(docs)} runs; give one name per run")
    return docs, list(names) if names is not None else auto


def agent_name(doc: Mapping[str, Any]) -> str:
    agent = doc.get("agent")
    if isinstance(agent, Mapping):
        return str(agent.get("name", "?"))
    return str(agent or "?")


def privileged(doc: Mapping[str, Any]) -> bool:
    """Whether the run's agent reads privileged state (the goal position: the oracle)."""
    agent = doc.get("agent")
    if isinstance(agent, Mapping):
        return bool(agent.get("privileged"))
    return bool(doc.get("privileged"))


@dataclass(frozen=True)
class Setting:
    """Everything that decides what a run's scores mean; equal settings are comparable."""

    kind: str  # "results" or "sweep"
    track: str
    manifest_id: str
    manifest_sha256: str
    split: str
    grid: str
    budget: str  # the budget; "swept" for a sweep
    modality: str
    distances: str

    def label(self) -> str:
        if self.kind == "sweep" and not self.manifest_sha256 and not self.grid:
            return f"sweep file of an older agl-bench (setting not recorded), C={self.distances}"
        sha = f" ({self.manifest_sha256[:12]})" if self.manifest_sha256 else ""
        parts = [f"{self.manifest_id}{sha} / {self.split}"]
        if self.track:
            parts.append(f"track {self.track}")
        what = [f"grid {self.grid}"] if self.grid else []
        what.append(f"B={self.budget}" if self.kind == "results" else "B swept")
        if self.modality:
            what.append(f"{self.modality} goals")
        what.append(f"C={self.distances}")
        parts.append(", ".join(what))
        return " | ".join(parts)

    def differences(self, other: Setting) -> list[str]:
        names = {
            "kind": "file kind",
            "track": "track",
            "manifest_id": "manifest",
            "manifest_sha256": "manifest content (sha256)",
            "split": "split",
            "grid": "grid",
            "budget": "budget",
            "modality": "goal modality",
            "distances": "distances",
        }
        out = [n for k, n in names.items() if getattr(self, k) != getattr(other, k)]
        if self.manifest_id != other.manifest_id and names["manifest_sha256"] in out:
            out.remove(names["manifest_sha256"])  # another manifest: its content differs too
        return out


def _span(values: Sequence[int]) -> str:
    vs = sorted(int(v) for v in values)
    if len(vs) > 2 and vs == list(range(vs[0], vs[-1] + 1)):
        return f"{vs[0]}-{vs[-1]}"
    return ",".join(str(v) for v in vs)


def setting_of(doc: Mapping[str, Any]) -> Setting:
    """The setting of a results or sweep document (missing fields of older sweep files: '')."""
    from agl_bench.core.tracks import track_from

    dataset = doc.get("dataset") or {}
    p = doc.get("protocol") or {}
    grid = p.get("grid") or {}
    grid_label = f"{grid['rows']}x{grid['cols']}" if grid else ""
    if is_sweep(doc):
        track = track_from(p).label() if p else ""
        return Setting(
            "sweep",
            track,
            str(dataset.get("manifest_id", "unknown manifest")),
            str(dataset.get("manifest_sha256", "")),
            str(dataset.get("split", "?")),
            grid_label,
            "swept",
            str(p.get("modality", "")),
            str(doc.get("distance")),
        )
    return Setting(
        "results",
        track_from(p).label(),
        str(dataset.get("manifest_id", "?")),
        str(dataset.get("manifest_sha256", "")),
        str(dataset.get("split", "?")),
        grid_label,
        str(p.get("budget", "?")),
        str(p.get("modality", "")),
        _span(p.get("distances") or []),
    )


@dataclass
class Group:
    """Runs of one setting: indices into the inputs, in input order."""

    setting: Setting
    members: list[int] = field(default_factory=list)


def group_runs(docs: Sequence[Mapping[str, Any]]) -> list[Group]:
    """Split runs into groups of one setting each, in order of first appearance."""
    groups: dict[Setting, Group] = {}
    for i, doc in enumerate(docs):
        s = setting_of(doc)
        groups.setdefault(s, Group(s)).members.append(i)
    return list(groups.values())


def split_note(groups: Sequence[Group], what: str) -> str | None:
    """The note saying why runs are shown apart (None for one group): which settings differ."""
    if len(groups) < 2:
        return None
    first = groups[0].setting
    differ: list[str] = []
    for g in groups[1:]:
        for d in first.differences(g.setting):
            if d not in differ:
                differ.append(d)
    return (
        f"these runs differ in {', '.join(differ)}; their scores are not comparable, so they "
        f"are shown as {len(groups)} {what}, one per setting"
    )


def run_labels(docs: Sequence[Mapping[str, Any]], names: Sequence[str]) -> list[str]:
    """Legend labels: the agent's name, ``[privileged]`` where so, and where two runs would
    share a label, the run's file name (or the run's number) to tell them apart."""
    base = [agent_name(d) + (" [privileged]" if privileged(d) else "") for d in docs]
    out = []
    for i, label in enumerate(base):
        if base.count(label) > 1:
            name = Path(names[i]).name if names[i] else f"run {i + 1}"
            label = f"{label} ({name})"
        out.append(label)
    # Two files of one name in different folders: number the rest.
    seen: dict[str, int] = {}
    for i, label in enumerate(out):
        seen[label] = seen.get(label, 0) + 1
        if seen[label] > 1:
            out[i] = f"{label} #{seen[label]}"
    return out


def sweep_document(
    agent: Mapping[str, Any],
    distance: int,
    entries: Sequence[Mapping[str, Any]],
    last_run: Mapping[str, Any],
) -> dict[str, Any]:
    """The file ``agl-bench sweep --out`` writes: ``kind``, ``schema_version``, ``agent`` (the
    name, kept a string as before), ``privileged``, ``distance``, ``dataset`` and ``protocol``
    (of the runs, without the budget, which the entries hold) and ``sweep`` (one entry per B)."""
    protocol = {k: v for k, v in (last_run.get("protocol") or {}).items() if k != "budget"}
    return {
        "kind": SWEEP_KIND,
        "schema_version": SWEEP_SCHEMA_VERSION,
        "agent": str(agent.get("name")),
        "privileged": bool(agent.get("privileged")),
        "distance": int(distance),
        "dataset": dict(last_run.get("dataset") or {}),
        "protocol": protocol,
        "sweep": [dict(e) for e in entries],
    }
