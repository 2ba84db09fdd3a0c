"""Views of a leaderboard: ranked sections, as a text table, Markdown or JSON (HTML: ``html.py``).

Entries fall into three sections that are never mixed, in every view:

* ``verified``: recomputed by ``agl-bench submit`` from per-episode records, in one of three
  *tiers*, all ranked and shown on every row: ``evaluated`` (the keeper evaluated the agent on
  private episodes, :mod:`agl_bench.leaderboard.evaluated`), ``reproduced`` (agl-bench re-ran
  the agent and every record was identical) and ``self-reported`` (not re-run);
* ``privileged``: verified, but the agent reads the goal position (the oracle); an upper bound,
  shown apart and not ranked;
* ``reported``: numbers copied from a paper, with the citation; not recomputed.

Within a section, entries are grouped by *track* (the protocol track, ``paper`` or ``search``;
dataset or manifest, split, grid, budget, goal modality, distance set): only entries of one
track are comparable, and the protocol track is part of every label. Each track is ranked by its
SR, best first: the mean of SR(C) over its distance set on the paper track, successes / episodes
pooled on the search track; equal SRs share a rank. Each track carries its references: the exact
random-walk SR and the exact blind optimum under that track's episode distribution (both
computed here from the track, grid, budget and distances, never taken from an entry; per bin of
C and pooled on the search track, whose columns are those bins, with each bin's own blind
optimum, an upper bound per bin); a ``norm.`` column (the normalized score) appears when entries
carry ``normalized``. The blind optimum on the evaluated episodes depends on the episodes, not the
track alone: it is shown when the track's verified entries (whose results ``agl-bench submit``
recomputed from their records) agree on it. Keys an entry lacks are not shown.
"""

from __future__ import annotations

import contextlib
import functools
import json
import unicodedata
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from agl_bench.core.errors import AglError, LeaderboardError, closest, unknown
from agl_bench.core.protocol import MODALITIES
from agl_bench.leaderboard.schema import LEADERBOARD_SCHEMA_VERSION
from agl_bench.score.tables import f3, f4, table

FORMATS = ("table", "md", "json", "html")

#: (kind, title, what it means), in display order.
SECTIONS: tuple[tuple[str, str, str], ...] = (
    ("verified", "Verified", "recomputed by agl-bench from the per-episode records"),
    (
        "privileged",
        "Privileged (not ranked)",
        "verified, but the agent reads the goal position: an upper bound, not a method",
    ),
    (
        "reported",
        "Reported",
        "numbers copied from papers, not recomputed here (no intervals: papers give no episode "
        "counts)",
    ),
)
SECTION_KINDS = tuple(kind for kind, _, _ in SECTIONS)

#: (tier, what it proves), in display order; entries without a tier are self-reported.
TIERS: tuple[tuple[str, str], ...] = (
    (
        "evaluated",
        "the board's keeper evaluated the agent itself, isolated and checked, on private episodes "
        "(and a private world for synthetic data); its SR and interval are shown beside the "
        "submitted one",
    ),
    ("reproduced", "agl-bench re-ran the agent and every per-episode record was identical"),
    (
        "self-reported",
        "numbers follow from legal per-episode records, but agl-bench did not re-run the agent",
    ),
)

_DATASET_ORDER = ("masa", "mm-gag", "xbd-pre", "xbd-disaster")


@dataclass(frozen=True)
class Setting:
    """What makes two entries comparable: one board table each (called ``Track`` before; the
    protocol's track is :class:`agl_bench.core.tracks.Track`, one field of it here).

    Attributes:
        dataset: The manifest id for verified entries, the dataset name for reported ones.
        split: Evaluation split.
        rows: Grid rows.
        cols: Grid columns.
        budget: Step budget B.
        modality: Goal modality.
        distances: The distance set the SR is taken over.
        name: The protocol track (``paper`` or ``search``; entries without one: ``paper``).
        version: The protocol track's version.
    """

    dataset: str
    split: str
    rows: int
    cols: int
    budget: int
    modality: str
    distances: tuple[int, ...]
    name: str = "paper"
    version: int = 1

    @classmethod
    def of(cls, entry: dict[str, Any]) -> Setting:
        t = entry["track"]
        protocol = t.get("protocol_track") or {}
        return cls(
            dataset=str(t.get("manifest_id") or t["dataset"]),
            split=str(t["split"]),
            rows=int(t["grid"]["rows"]),
            cols=int(t["grid"]["cols"]),
            budget=int(t["budget"]),
            modality=str(t["modality"]),
            distances=tuple(int(d) for d in t["distances"]),
            name=str(protocol.get("name", "paper")),
            version=int(protocol.get("version", 1)),
        )

    def protocol(self) -> Any:
        """The :class:`agl_bench.core.tracks.Track` this leaderboard track follows (None when this
        agl-bench does not know it)."""
        from agl_bench.core.tracks import get_track

        try:
            return get_track(self.name, self.version)
        except AglError:
            return None

    def pooled(self) -> bool:
        """True for a track whose SR is pooled over episodes (search)."""
        protocol = self.protocol()
        return bool(protocol is not None and protocol.pooled)

    def bins(self) -> dict[str, tuple[int, ...]]:
        """Bin label -> distances, for a pooled track; empty otherwise."""
        protocol = self.protocol()
        if protocol is None or not protocol.pooled:
            return {}
        labels: dict[str, tuple[int, ...]] = protocol.bin_labels(self.distances)
        return labels

    def label(self) -> str:
        return (
            f"{self.dataset}, {self.split} split, {self.rows}x{self.cols} grid, B={self.budget}, "
            f"{self.modality} goals, {self.name} track v{self.version}"
        )

    def sort_key(self) -> tuple[Any, ...]:
        name = self.dataset.lower()
        order = _DATASET_ORDER.index(name) if name in _DATASET_ORDER else len(_DATASET_ORDER)
        modality = MODALITIES.index(self.modality) if self.modality in MODALITIES else 99
        protocol = (self.name != "paper", self.name, self.version)
        return (*protocol, self.rows * self.cols, order, name, modality, self.budget, self.split)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "dataset": self.dataset,
            "split": self.split,
            "grid": {"rows": self.rows, "cols": self.cols},
            "budget": self.budget,
            "modality": self.modality,
            "distances": list(self.distances),
            "protocol_track": {"name": self.name, "version": self.version},
        }
        bins = self.bins()
        if bins:
            out["aggregation"] = "pooled"
            out["bins"] = list(bins)
        return out


def section_of(entry: dict[str, Any]) -> str:
    """``verified``, ``privileged`` or ``reported``."""
    if entry["kind"] == "reported":
        return "reported"
    return "privileged" if entry["agent"].get("privileged") else "verified"


def tier_of(entry: dict[str, Any]) -> str | None:
    """``evaluated``, ``reproduced`` or ``self-reported`` for a verified entry (no tier:
    self-reported); None for a reported one."""
    if entry["kind"] == "reported":
        return None
    tier = entry.get("tier")
    return tier if tier in ("evaluated", "reproduced") else "self-reported"


def evaluated_sr(entry: dict[str, Any]) -> str:
    """The keeper's SR and interval of an evaluated entry (its first private run, then the
    others), with ``!`` where the submitted SR lies outside that interval; ``-`` otherwise."""
    ev = entry.get("evaluation")
    if not isinstance(ev, dict) or not isinstance(ev.get("runs"), list):
        return "-"
    outside = ev.get("submitted_outside") or []
    parts = []
    for r in ev["runs"]:
        flag = " !" if r.get("what") in outside else ""
        parts.append(f"{f3(r['sr'])} [{f3(r['sr_ci_low'])}, {f3(r['sr_ci_high'])}]{flag}")
    return "; ".join(parts)


def has_evaluated(track: dict[str, Any]) -> bool:
    """True when some entry of a view's track was evaluated by the keeper."""
    return any(isinstance(e.get("evaluation"), dict) for e in track["entries"])


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


@functools.lru_cache(maxsize=64)
def _random_walk(rows: int, cols: int, budget: int, distances: tuple[int, ...]) -> dict[str, float]:
    from agl_bench.core.protocol import Grid
    from agl_bench.score.reference import random_walk_sr

    sr = random_walk_sr(Grid(rows, cols), budget, distances)
    return {str(c): round(float(sr[c]), 6) for c in distances}


@functools.lru_cache(maxsize=64)
def _blind(
    rows: int, cols: int, budget: int, distances: tuple[int, ...]
) -> tuple[dict[str, float], float, bool]:
    from agl_bench.core.protocol import Grid
    from agl_bench.score.reference import blind_reference

    ref = blind_reference(Grid(rows, cols), budget, distances)
    per_c = {str(c): round(float(ref.sr[c]), 6) for c in distances}
    return per_c, round(float(ref.mean), 6), bool(ref.exact)


def _pooled_reference(track: Setting) -> dict[str, Any]:
    """The references of a pooled (search) track: per C, per bin of C and pooled, for the
    random walk and the blind optimum under that track's distribution."""
    from agl_bench.core.protocol import Grid
    from agl_bench.score.reference import (
        bin_optimum,
        blind_reference,
        random_walk_bins,
        random_walk_pooled,
        random_walk_sr,
    )

    grid, bins = Grid(track.rows, track.cols), track.bins()
    random = random_walk_sr(grid, track.budget, track.distances)
    blind = blind_reference(grid, track.budget, track.distances, objective="pooled")
    return {
        "random_walk_sr": {str(c): round(float(random[c]), 6) for c in track.distances},
        "random_walk_sr_bins": {
            k: round(v, 6) for k, v in random_walk_bins(grid, track.budget, bins).items()
        },
        "random_walk_sr_pooled": round(random_walk_pooled(grid, track.budget, track.distances), 6),
        "blind_sr": {str(c): round(float(blind.sr[c]), 6) for c in track.distances},
        "blind_sr_bins": {k: round(v, 6) for k, v in blind.bin_sr(bins).items()},
        "blind_sr_pooled": round(float(blind.mean), 6),
        "blind_exact": bool(blind.exact),
        # Each bin's own blind optimum: an upper bound per bin (one policy need not reach all).
        "blind_sr_bin_optimum": {
            k: round(float(r.mean), 6) for k, r in bin_optimum(grid, track.budget, bins).items()
        },
    }


def _evaluated(entries: Sequence[dict[str, Any]], key: str) -> float | None:
    """The blind optimum on the evaluated episodes that every entry carrying one states (the
    entries' ``reference.<key>``), or None when none does or they differ."""
    values = {
        float(v)
        for e in entries
        if isinstance(e.get("reference"), dict) and _number(v := e["reference"].get(key))
    }
    return values.pop() if len(values) == 1 else None


def track_reference(track: Setting, entries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A track's references, computed here from its protocol track, grid, budget and
    distances: the exact random-walk SR per C and its mean, and the exact blind optimum (or its
    proven lower bound); for a pooled (search) track per bin of C and pooled instead of the
    means (``*_bins``, ``*_pooled``)."""
    out: dict[str, Any] = {}
    if track.pooled():
        with contextlib.suppress(AglError, ValueError, KeyError):  # none shown if it fails
            out.update(_pooled_reference(track))
        if (value := _evaluated(entries, "blind_sr_evaluated_pooled")) is not None:
            out["blind_sr_evaluated_pooled"] = value
        methods = sorted({e["ci_method"] for e in entries if isinstance(e.get("ci_method"), str)})
        if methods:
            out["ci_method"] = "; ".join(methods)
        return out
    try:
        random = _random_walk(track.rows, track.cols, track.budget, track.distances)
    except (AglError, ValueError, KeyError):  # a track the reference cannot handle: none shown
        random = {}
    if random:
        out["random_walk_sr"] = random
        out["random_walk_sr_mean"] = round(sum(random.values()) / len(random), 6)
    try:
        blind = _blind(track.rows, track.cols, track.budget, track.distances)
    except (AglError, ValueError, KeyError):
        blind = None
    if blind is not None:
        out["blind_sr"], out["blind_sr_mean"], out["blind_exact"] = blind
    if (value := _evaluated(entries, "blind_sr_evaluated_mean")) is not None:
        out["blind_sr_evaluated_mean"] = value
    methods = sorted({e["ci_method"] for e in entries if isinstance(e.get("ci_method"), str)})
    if methods:
        out["ci_method"] = "; ".join(methods)
    return out


def ranked(entries: Iterable[dict[str, Any]], with_rank: bool = True) -> list[dict[str, Any]]:
    """Entries best first (mean SR, then name), each a copy with ``rank`` (ties share a rank)."""
    ordered = sorted(entries, key=lambda e: (-round(e["sr"], 6), e["name"].casefold(), e["id"]))
    out: list[dict[str, Any]] = []
    for i, entry in enumerate(ordered):
        rank: int | None = None
        if with_rank:
            same = out and round(out[-1]["sr"], 6) == round(entry["sr"], 6)
            rank = out[-1]["rank"] if same else i + 1
        out.append({"rank": rank, **entry})
    return out


def rank_of(entries: Sequence[dict[str, Any]], entry_id: str) -> tuple[int | None, int]:
    """``(rank, entries in its section and track)`` of one entry of a board."""
    target = next(e for e in entries if e["id"] == entry_id)
    track, section = Setting.of(target), section_of(target)
    peers = [e for e in entries if section_of(e) == section and Setting.of(e) == track]
    rows = ranked(peers, with_rank=section != "privileged")
    return next(r["rank"] for r in rows if r["id"] == entry_id), len(rows)


def _matches_dataset(entry: dict[str, Any], dataset: str) -> bool:
    t = entry["track"]
    names = {str(t["dataset"]).casefold(), str(t.get("manifest_id", "")).casefold()}
    return dataset.casefold() in names


def build_view(
    board: dict[str, Any], dataset: str | None = None, modality: str | None = None
) -> dict[str, Any]:
    """The filtered, ranked board as plain JSON: what every format renders."""
    entries: list[dict[str, Any]] = list(board["entries"])
    if dataset is not None:
        choices = sorted(
            {str(e["track"]["dataset"]) for e in entries}
            | {str(e["track"]["manifest_id"]) for e in entries if "manifest_id" in e["track"]}
        )
        if not any(_matches_dataset(e, dataset) for e in entries):
            raise LeaderboardError(
                f"no entry of the leaderboard has dataset={dataset!r}.{closest(dataset, choices)} "
                f"Datasets on it: {', '.join(choices) or '(none)'}"
            )
        entries = [e for e in entries if _matches_dataset(e, dataset)]
    if modality is not None:
        if modality not in MODALITIES:
            raise unknown("modality", modality, MODALITIES)
        entries = [e for e in entries if e["track"]["modality"] == modality]
    entries = [e if tier_of(e) is None else {**e, "tier": tier_of(e)} for e in entries]
    sections = []
    for kind, title, description in SECTIONS:
        mine = [e for e in entries if section_of(e) == kind]
        tracks = sorted({Setting.of(e) for e in mine}, key=Setting.sort_key)
        rows = []
        for track in tracks:
            ordered = ranked(
                (e for e in mine if Setting.of(e) == track), with_rank=kind != "privileged"
            )
            rows.append(
                {
                    "label": track.label(),
                    "track": track.to_json(),
                    "reference": track_reference(track, ordered),
                    "entries": ordered,
                }
            )
        sections.append({"kind": kind, "title": title, "description": description, "tracks": rows})
    citations: dict[str, str] = {}
    for e in entries:
        if "citation" in e:
            citations.setdefault(e["citation"]["key"], e["citation"]["text"])
    return {
        "leaderboard_schema_version": LEADERBOARD_SCHEMA_VERSION,
        "title": board.get("title", "agl-bench leaderboard"),
        "ranking": (
            "the track's SR (paper: the mean over its distance set; search: pooled over "
            "episodes), best first; equal SRs share a rank"
        ),
        "tiers": [{"tier": t, "description": d} for t, d in TIERS],
        "filters": {"dataset": dataset, "modality": modality},
        "sections": sections,
        "citations": [{"key": k, "text": v} for k, v in citations.items()],
    }


# -- cells shared by the text and Markdown tables ------------------------------------------------
def plain(text: object) -> str:
    """A string safe to print on a terminal: control and format characters become ``\\uXXXX``."""
    out = []
    for ch in str(text):
        if unicodedata.category(ch) in ("Cc", "Cf", "Zl", "Zp"):
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return "".join(out)


def _per_c(entry: dict[str, Any], c: int) -> str:
    m = entry["per_distance"].get(str(c))
    if m is None:
        return "-"
    if "ci_low" in m:
        return f"{f3(m['sr'])} [{f3(m['ci_low'])}, {f3(m['ci_high'])}]"
    return f4(m["sr"])


def _mean_sr(entry: dict[str, Any]) -> str:
    std = entry.get("trial_sr_std")
    if entry.get("trials", 1) > 1 and std is not None:
        return f"{f4(entry['sr'])} ± {f3(std)}"
    return f4(entry["sr"])


def _citation_numbers(view: dict[str, Any]) -> dict[str, int]:
    return {c["key"]: i + 1 for i, c in enumerate(view["citations"])}


def _per_bin(entry: dict[str, Any], label: str) -> str:
    m = (entry.get("per_bin") or {}).get(label)
    if m is None:
        return "-"
    if "ci_low" in m:
        return f"{f3(m['sr'])} [{f3(m['ci_low'])}, {f3(m['ci_high'])}]"
    return f4(m["sr"])


def _rows(
    kind: str, track: dict[str, Any], cites: dict[str, int]
) -> tuple[list[str], list[list[str]], str]:
    bins = track["track"].get("bins")
    if bins:
        return _pooled_rows(kind, track, list(bins), cites)
    distances = track["track"]["distances"]
    per_c = [f"C={c}" for c in distances]
    rows: list[list[str]] = []
    if kind == "reported":
        headers = ["rank", "name", "SR", *per_c, "source"]
        for e in track["entries"]:
            cite = e["citation"]
            source = f"[{cites.get(cite['key'], '?')}] {cite['source']}"
            rows.append(
                [str(e["rank"]), e["name"], f4(e["sr"])]
                + [_per_c(e, c) for c in distances]
                + [source]
            )
        return headers, rows, "rl" + "r" * (len(per_c) + 1) + "l"
    norm = has_normalized(track)
    ev = has_evaluated(track)
    headers = ["rank", "name", "agent", "tier", "SR", *(["evaluated SR"] if ev else [])]
    headers += [*(["norm."] if norm else []), *per_c, "trials", "n", "results"]
    for e in track["entries"]:
        rows.append(
            ["-" if e["rank"] is None else str(e["rank"]), e["name"], e["agent"]["name"]]
            + [str(tier_of(e)), _mean_sr(e)]
            + ([evaluated_sr(e)] if ev else [])
            + ([_normalized(e)] if norm else [])
            + [_per_c(e, c) for c in distances]
            + [str(e["trials"]), str(e.get("n", "")), e["results_sha256"][:12]]
        )
    return headers, rows, "rlll" + "r" * (len(per_c) + 3 + int(norm) + int(ev)) + "l"


def _pooled_rows(
    kind: str, track: dict[str, Any], bins: list[str], cites: dict[str, int]
) -> tuple[list[str], list[list[str]], str]:
    """A pooled (search) track's rows: the pooled SR with its interval, then one column per
    bin of C."""
    per_bin = [f"C={b}" for b in bins]
    rows: list[list[str]] = []
    if kind == "reported":
        headers = ["rank", "name", "SR (pooled)", *per_bin, "source"]
        for e in track["entries"]:
            cite = e["citation"]
            source = f"[{cites.get(cite['key'], '?')}] {cite['source']}"
            rows.append(
                [str(e["rank"]), e["name"], f4(e["sr"])] + [_per_bin(e, b) for b in bins] + [source]
            )
        return headers, rows, "rl" + "r" * (len(bins) + 1) + "l"
    norm = has_normalized(track)
    ev = has_evaluated(track)
    headers = ["rank", "name", "agent", "tier", "SR (pooled)", "95% CI"]
    headers += [*(["evaluated SR"] if ev else []), *(["norm."] if norm else [])]
    headers += [*per_bin, "trials", "n", "results"]
    for e in track["entries"]:
        ci = "-"
        if _number(e.get("sr_ci_low")) and _number(e.get("sr_ci_high")):
            ci = f"[{f3(e['sr_ci_low'])}, {f3(e['sr_ci_high'])}]"
        rows.append(
            ["-" if e["rank"] is None else str(e["rank"]), e["name"], e["agent"]["name"]]
            + [str(tier_of(e)), _mean_sr(e), ci]
            + ([evaluated_sr(e)] if ev else [])
            + ([_normalized(e)] if norm else [])
            + [_per_bin(e, b) for b in bins]
            + [str(e["trials"]), str(e.get("n", "")), e["results_sha256"][:12]]
        )
    return headers, rows, "rlll" + "r" * (len(bins) + 4 + int(norm) + int(ev)) + "l"


def has_normalized(track: dict[str, Any]) -> bool:
    """True when some entry of a view's track carries a mean normalized score."""
    return any(_number(e.get("normalized")) for e in track["entries"])


def _normalized(entry: dict[str, Any]) -> str:
    value = entry.get("normalized")
    return f4(value) if _number(value) else "-"


def _ref_values(values: dict[str, Any], mean: Any, distances: Sequence[int]) -> str:
    per_c = ", ".join(f"C={c} {f4(values[str(c)])}" for c in distances if str(c) in values)
    return f"{f4(mean)} ({per_c})" if _number(mean) else per_c


def _bin_values(values: dict[str, Any], pooled: Any, bins: Sequence[str]) -> str:
    per_bin = ", ".join(f"C={b} {f4(values[b])}" for b in bins if b in values)
    return f"{f4(pooled)} pooled ({per_bin})" if _number(pooled) else per_bin


def reference_lines(track: dict[str, Any]) -> list[str]:
    """The track's references in words (random walk, blind, interval method); [] when none."""
    ref = track.get("reference") or {}
    distances = track["track"]["distances"]
    bins = track["track"].get("bins")
    if bins:
        parts = []
        if ref.get("random_walk_sr_bins"):
            values = _bin_values(ref["random_walk_sr_bins"], ref.get("random_walk_sr_pooled"), bins)
            parts.append(f"random walk (exact) SR {values}")
        if ref.get("blind_sr_bins"):
            kind = "exact" if ref.get("blind_exact") is True else "lower bound"
            values = _bin_values(ref["blind_sr_bins"], ref.get("blind_sr_pooled"), bins)
            parts.append(f"blind ({kind}) SR {values}")
        if ref.get("blind_sr_bin_optimum"):
            values = _bin_values(ref["blind_sr_bin_optimum"], None, bins)
            parts.append(f"each bin's own blind optimum (an upper bound per bin) {values}")
        if _number(ref.get("blind_sr_evaluated_pooled")):
            value = f4(ref["blind_sr_evaluated_pooled"])
            parts.append(f"blind on the evaluated episodes {value} pooled")
        lines = ["references: " + "; ".join(parts)] if parts else []
        if ref.get("ci_method"):
            lines.append(f"intervals: {ref['ci_method']}")
        return lines
    parts = []
    if ref.get("random_walk_sr"):
        values = _ref_values(ref["random_walk_sr"], ref.get("random_walk_sr_mean"), distances)
        parts.append(f"random walk (exact) SR {values}")
    if ref.get("blind_sr"):
        exact = ref.get("blind_exact")
        kind = "exact" if exact is True else ("lower bound" if exact is False else "from results")
        values = _ref_values(ref["blind_sr"], ref.get("blind_sr_mean"), distances)
        parts.append(f"blind ({kind}) SR {values}")
    if _number(ref.get("blind_sr_evaluated_mean")):
        parts.append(f"blind on the evaluated episodes {f4(ref['blind_sr_evaluated_mean'])} mean")
    lines = ["references: " + "; ".join(parts)] if parts else []
    if ref.get("ci_method"):
        lines.append(f"intervals: {ref['ci_method']}")
    return lines


_INTRO = (
    "Ranked by mean SR over each track's distance set (SR per C with 95 % intervals; "
    "± is the std over trials); search-track tables rank by SR pooled over episodes, with "
    "columns per bin of C. Tier: reproduced = agl-bench re-ran the agent and every "
    "record was identical; self-reported = consistent, legal records, not re-run. "
    "norm. = (SR - blind) / (1 - blind) on the mean SR over C (search: on the pooled SR), blind "
    "being the larger of the exact blind optimum and the blind optimum on the entry's evaluated "
    "episodes, where shown."
)
_EMPTY = "no entries yet; add one with `agl-bench submit RESULTS.json`"


def render_table(view: dict[str, Any]) -> str:
    """The terminal view."""
    cites = _citation_numbers(view)
    lines = [plain(view["title"]), _INTRO]
    for section in view["sections"]:
        lines += ["", f"== {section['title'].upper()}: {section['description']} =="]
        if not section["tracks"]:
            lines.append(f"({_EMPTY if section['kind'] == 'verified' else 'no entries'})")
        for track in section["tracks"]:
            headers, rows, align = _rows(section["kind"], track, cites)
            safe = [[plain(cell) for cell in row] for row in rows]
            lines += ["", plain(track["label"]), table(headers, safe, align)]
            lines += [plain(line) for line in reference_lines(track)]
    if view["citations"]:
        lines.append("")
        lines += [f"[{cites[c['key']]}] {plain(c['text'])}" for c in view["citations"]]
    return "\n".join(lines) + "\n"


_MD_SPECIAL = set("\\`*_[]|~")


def md_escape(text: object) -> str:
    """A string that Markdown shows as itself inside a table cell (``|`` and markup escaped,
    ``<``, ``>`` and ``&`` as entities, control characters as ``\\uXXXX``)."""
    out = []
    for ch in plain(text):
        if ch in _MD_SPECIAL:
            out.append("\\" + ch)
        elif ch == "<":
            out.append("&lt;")
        elif ch == ">":
            out.append("&gt;")
        elif ch == "&":
            out.append("&amp;")
        else:
            out.append(ch)
    return "".join(out)


def render_markdown(view: dict[str, Any]) -> str:
    """The Markdown view (GitHub tables)."""
    cites = _citation_numbers(view)
    lines = [f"# {md_escape(view['title'])}", "", _INTRO]
    for section in view["sections"]:
        lines += ["", f"## {section['title']}", "", f"_{section['description']}_"]
        if not section["tracks"]:
            lines += ["", _EMPTY if section["kind"] == "verified" else "no entries"]
        for track in section["tracks"]:
            headers, rows, align = _rows(section["kind"], track, cites)
            rule = ["---:" if a == "r" else "---" for a in align]
            lines += ["", f"### {md_escape(track['label'])}", ""]
            lines.append("| " + " | ".join(headers) + " |")
            lines.append("|" + "|".join(rule) + "|")
            lines += ["| " + " | ".join(md_escape(c) for c in row) + " |" for row in rows]
            refs = reference_lines(track)
            if refs:
                lines += ["", *(f"_{md_escape(line)}_  " for line in refs)]
    if view["citations"]:
        lines += ["", "## References", ""]
        lines += [f"{cites[c['key']]}. {md_escape(c['text'])}" for c in view["citations"]]
    return "\n".join(lines) + "\n"


def render_json(view: dict[str, Any]) -> str:
    """The JSON view: the ranked, filtered sections (deterministic)."""
    return json.dumps(view, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def render(view: dict[str, Any], fmt: str) -> str:
    """Render ``view`` in one of :data:`FORMATS`."""
    if fmt == "table":
        return render_table(view)
    if fmt == "md":
        return render_markdown(view)
    if fmt == "json":
        return render_json(view)
    if fmt == "html":
        from agl_bench.leaderboard.html import render_html

        return render_html(view)
    raise unknown("format", fmt, FORMATS)
