"""Plain-text tables for the terminal."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]], align: str | None = None) -> str:
    """An aligned text table; ``align`` is one of ``l``/``r`` per column (default: first left)."""
    cells = [[str(h) for h in headers]] + [["" if v is None else str(v) for v in r] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    align = align or ("l" + "r" * (len(headers) - 1))

    def fmt(row: list[str]) -> str:
        parts = [
            v.ljust(w) if a == "l" else v.rjust(w)
            for v, w, a in zip(row, widths, align, strict=True)
        ]
        return "  ".join(parts).rstrip()

    lines = [fmt(cells[0]), "  ".join("-" * w for w in widths)]
    lines += [fmt(r) for r in cells[1:]]
    return "\n".join(lines)


def fixed(x: float | None, digits: int = 3) -> str:
    """``x`` to ``digits`` places, ``-`` for None, and never ``-0.000`` (a value that rounds to
    zero prints as ``0.000``)."""
    return "-" if x is None else f"{round(x, digits) + 0.0:.{digits}f}"


def f3(x: float | None) -> str:
    return fixed(x, 3)


def f4(x: float | None) -> str:
    return fixed(x, 4)


def interval(value: float | None, low: float | None, high: float | None, digits: int = 3) -> str:
    """``value [low, high]`` to ``digits`` places (``-`` when any is missing)."""
    if value is None or low is None or high is None:
        return "-"
    return f"{fixed(value, digits)} [{fixed(low, digits)}, {fixed(high, digits)}]"


def blind_of(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The blind reference of a results document.

    Returns ``sr`` (per C, string keys), ``mean`` (the track's overall value: the mean over C,
    or for the search track the pooled SR), ``exact``, ``upper`` (per C or None) and
    ``upper_mean``; for a pooled track also ``bins`` (per bin of C, the split of the one optimal
    policy) and ``upper_bins``. Results files written before the blind reference existed lack
    it; then it is computed from the document's protocol (track, grid, budget, distances).

    Also the blind optimum on the evaluated episodes (:func:`_with_evaluated`): ``evaluated``
    (per C; empty for older files), ``evaluated_mean``, ``evaluated_exact``,
    ``evaluated_upper_mean`` and ``against`` (what the normalized scores use: ``sr``, ``mean``
    or ``pooled``, ``bins``); for a pooled track ``bin_optimum`` (each bin's own optimum, an
    upper bound per bin) and ``evaluated_bins``.
    """
    return _with_evaluated(_blind_exact(doc), doc)


def _with_evaluated(out: dict[str, Any], doc: Mapping[str, Any]) -> dict[str, Any]:
    """Add the evaluated-episode blind values of ``doc``'s reference block to ``out``."""
    from agl_bench.score.reference import normalizing_blind

    ref = doc.get("reference") or {}
    pooled = "bins" in out
    out["evaluated"] = {str(c): float(v) for c, v in (ref.get("blind_sr_evaluated") or {}).items()}
    out["evaluated_mean"] = ref.get(
        "blind_sr_evaluated_pooled" if pooled else "blind_sr_evaluated_mean"
    )
    out["evaluated_exact"] = bool(ref.get("blind_evaluated_exact", True))
    out["evaluated_upper_mean"] = ref.get(
        "blind_evaluated_upper_pooled" if pooled else "blind_evaluated_upper_mean"
    )
    against = ref.get("normalized_against")
    if not against:
        base = {"blind_sr": out["sr"], "blind_sr_mean": out["mean"]}
        if pooled:
            base = {"blind_sr": out["sr"], "blind_sr_pooled": out["mean"]}
            base["blind_sr_bins"] = out["bins"]
        against = normalizing_blind({**base, **ref})
    out["against"] = dict(against)
    if pooled:
        out["bin_optimum"] = {
            str(k): float(v) for k, v in (ref.get("blind_sr_bin_optimum") or {}).items()
        }
        out["evaluated_bins"] = {
            str(k): float(v) for k, v in (ref.get("blind_sr_evaluated_bins") or {}).items()
        }
        out["bins_exact"] = bool(ref.get("blind_bins_exact", True))
    return out


def _blind_exact(doc: Mapping[str, Any]) -> dict[str, Any]:
    from agl_bench.core.tracks import track_from

    track = track_from(doc.get("protocol"))
    ref = doc.get("reference") or {}
    if ref.get("blind_sr") and (not track.pooled or "blind_sr_pooled" in ref):
        sr = {str(c): float(v) for c, v in ref["blind_sr"].items()}
        upper = ref.get("blind_upper")
        out = {
            "sr": sr,
            "mean": ref.get("blind_sr_mean", sum(sr.values()) / len(sr)),
            "exact": bool(ref.get("blind_exact", True)),
            "upper": {str(c): float(v) for c, v in upper.items()} if upper else None,
            "upper_mean": ref.get("blind_upper_mean"),
        }
        if track.pooled:
            out.update(
                mean=ref["blind_sr_pooled"],
                upper_mean=ref.get("blind_upper_pooled"),
                bins={str(k): float(v) for k, v in (ref.get("blind_sr_bins") or {}).items()},
                upper_bins=ref.get("blind_upper_bins"),
            )
        return out
    from agl_bench.core.protocol import Grid
    from agl_bench.score.reference import blind_reference

    p = doc["protocol"]
    grid = Grid(int(p["grid"]["rows"]), int(p["grid"]["cols"]))
    distances = tuple(int(c) for c in p["distances"])
    if track.pooled:
        blind = blind_reference(grid, int(p["budget"]), distances, objective=track.aggregation)
    else:
        blind = blind_reference(grid, int(p["budget"]), distances)
    out = {
        "sr": {str(c): round(v, 6) for c, v in blind.sr.items()},
        "mean": round(blind.mean, 6),
        "exact": blind.exact,
        "upper": ({str(c): round(v, 6) for c, v in blind.upper.items()} if blind.upper else None),
        "upper_mean": blind.upper_mean,
    }
    if track.pooled:
        bins = track.bin_labels(distances)
        upper_bins = blind.bin_upper(bins)
        out["bins"] = {k: round(v, 6) for k, v in blind.bin_sr(bins).items()}
        out["upper_bins"] = (
            {k: round(v, 6) for k, v in upper_bins.items()} if upper_bins is not None else None
        )
    return out


def blind_label(blind: Mapping[str, Any]) -> str:
    """Column header of the blind reference: ``blind (exact)`` or ``blind (lower bound)``."""
    return "blind (exact)" if blind["exact"] else "blind (lower bound)"


def evaluated_label(blind: Mapping[str, Any]) -> str:
    """Column header of the blind optimum on the evaluated episodes."""
    exact = blind.get("evaluated_exact", True)
    return "blind (these episodes)" if exact else "blind (these episodes, lower bound)"


def evaluated_note(blind: Mapping[str, Any]) -> str:
    """The footnote line of the evaluated-episode blind column."""
    line = (
        f"{evaluated_label(blind)}: SR on these episodes of the best blind policy for these very "
        "episodes (one that knows the list); norm. uses the larger of the two blind columns"
    )
    if not blind.get("evaluated_exact", True):
        line += (
            f"; not known exactly: no blind agent exceeds {f4(blind.get('evaluated_upper_mean'))}"
            " overall on them, norm. uses the lower bound"
        )
    if not blind.get("evaluated"):
        line += " ('-': the results file predates it; norm. uses the exact blind)"
    return line + "."


def blind_note(blind: Mapping[str, Any]) -> str:
    """Footnote lines explaining the blind and ``norm.`` columns."""
    lines = [
        f"{blind_label(blind)}: SR of the best agent that never looks (one fixed path per start), "
        "over all pairs at each C;",
        evaluated_note(blind),
        "norm. = (SR - blind) / (1 - blind): 0 = the blind optimum, 1 = perfect, '-' where "
        "blind = 1 (undefined); the mean row's norm. is the normalized mean, (mean SR - mean "
        "blind) / (1 - mean blind) over every C.",
    ]
    if not blind["exact"]:
        upper = blind.get("upper") or {}
        per = ", ".join(f"C={c}: {f4(v)}" for c, v in upper.items())
        lines.append(
            f"the blind optimum is not known exactly here: no blind agent exceeds {per} "
            f"(mean {f4(blind.get('upper_mean'))}); norm. is computed from the lower bound."
        )
    return "\n".join(lines)


def _norm(m: Mapping[str, Any], blind: float | None) -> float | None:
    from agl_bench.score.reference import normalized

    if m.get("normalized") is not None:
        return float(m["normalized"])
    if blind is None:
        return None
    return normalized(float(m["sr"]), blind)


def metric_headers(blind: dict[str, Any]) -> list[str]:
    """The columns of a results table, per distance C or per bin of C."""
    return [
        "C",
        "n",
        "SR",
        "95% CI",
        "SPL",
        "steps|success",
        "dist|failure",
        "random exact (all pairs)",
        "(these episodes)",
        blind_label(blind),
        evaluated_label(blind),
        "norm.",
    ]


def results_table(doc: Mapping[str, Any]) -> str:
    """Per-C table of a results document, with the exact random-walk SR and the blind reference
    (and the score normalized to it) beside it, and footnotes on the interval and the blind.
    A search-track run (pooled SR) gets one row per bin of C and a pooled row instead."""
    from agl_bench.core.tracks import track_from

    if track_from(doc.get("protocol")).pooled:
        return pooled_table(doc)
    metrics = doc["metrics"]
    ref = doc.get("reference", {}).get("random_walk_sr", {})
    ref_eps = doc.get("reference", {}).get("random_walk_sr_episodes", {})
    blind = blind_of(doc)
    against = blind["against"]
    evaluated = blind["evaluated"]
    rows = []
    for c in doc["protocol"]["distances"]:
        m = metrics["per_distance"][str(c)]
        b = blind["sr"].get(str(c))
        norm = _norm(m, (against.get("sr") or {}).get(str(c), b))
        rows.append(
            [
                c,
                m["n"],
                f4(m["sr"]),
                f"[{f3(m['ci_low'])}, {f3(m['ci_high'])}]",
                f3(m["spl"]),
                f3(m["mean_steps_success"]),
                f3(m["mean_final_distance_failure"]),
                f4(ref.get(str(c))),
                f4(ref_eps.get(str(c))),
                f4(b),
                f4(evaluated.get(str(c))),
                f3(norm),
            ]
        )
    mean_ci = ""
    if metrics.get("sr_ci_low") is not None and metrics.get("sr_ci_high") is not None:
        mean_ci = f"[{f3(metrics['sr_ci_low'])}, {f3(metrics['sr_ci_high'])}]"
    mean_norm = metrics.get("normalized")
    if mean_norm is None and against.get("mean") is not None:
        mean_norm = _norm({"sr": metrics["sr"]}, float(against["mean"]))
    blind_sr = list(blind["sr"].values())
    rows.append(
        [
            "mean",
            metrics["n"],
            f4(metrics["sr"]),
            mean_ci,
            f3(metrics["spl"]),
            "",
            "",
            f4(sum(ref.values()) / len(ref)) if ref else "",
            f4(sum(ref_eps.values()) / len(ref_eps)) if ref_eps else "",
            f4(sum(blind_sr) / len(blind_sr)) if blind_sr else "",
            f4(blind["evaluated_mean"]),
            f3(mean_norm),
        ]
    )
    headers = metric_headers(blind)
    ci = metrics.get("ci_method") or "Wilson score interval (older results file)"
    return f"{table(headers, rows)}\n95% CI: {ci}\n{blind_note(blind)}"


def pooled_table(doc: Mapping[str, Any]) -> str:
    """The table of a pooled-track (search) run: one row per bin of C, then the pooled SR, each
    with its interval, the exact random-walk SR (over all pairs, and on these episodes), the
    blind reference and the normalized score."""
    metrics, ref = doc["metrics"], doc.get("reference") or {}
    blind = blind_of(doc)
    rw_bins = ref.get("random_walk_sr_bins") or {}
    rw_eps_bins = ref.get("random_walk_sr_episodes_bins") or {}
    # Per bin: each bin's own blind optimum (an upper bound per bin); older files: the split.
    blind_bins = blind.get("bin_optimum") or blind.get("bins") or {}
    evaluated_bins = blind.get("evaluated_bins") or {}
    against_bins = blind["against"].get("bins") or {}
    rows = []
    for label, m in (metrics.get("per_bin") or {}).items():
        b = blind_bins.get(label)
        norm = _norm(m, against_bins.get(label, b))
        rows.append(
            [
                label,
                m["n"],
                f4(m["sr"]),
                f"[{f3(m['ci_low'])}, {f3(m['ci_high'])}]",
                f3(m["spl"]),
                f3(m["mean_steps_success"]),
                f3(m["mean_final_distance_failure"]),
                f4(rw_bins.get(label)),
                f4(rw_eps_bins.get(label)),
                f4(b),
                f4(evaluated_bins.get(label)),
                f3(norm),
            ]
        )
    ci = ""
    if metrics.get("sr_ci_low") is not None and metrics.get("sr_ci_high") is not None:
        ci = f"[{f3(metrics['sr_ci_low'])}, {f3(metrics['sr_ci_high'])}]"
    rows.append(
        [
            "pooled",
            metrics["n"],
            f4(metrics["sr"]),
            ci,
            f3(metrics["spl"]),
            "",
            "",
            f4(ref.get("random_walk_sr_pooled")),
            f4(ref.get("random_walk_sr_episodes_pooled")),
            f4(blind["mean"]),
            f4(blind.get("evaluated_mean")),
            f3(metrics.get("normalized")),
        ]
    )
    headers = metric_headers(blind)
    own = bool(blind.get("bin_optimum"))
    if own:
        headers[-3] = f"{blind_label(blind)} *"
        headers[-2] = f"{evaluated_label(blind)} *"
    per_bin = (
        "* per bin, that bin's own blind optimum: an upper bound per bin (no single blind policy "
        "reaches every bin's at once); in the 'these episodes' column the bin's own optimum on "
        "its evaluated episodes"
        if own
        else "per bin, the split of that one policy"
    )
    notes = [
        f"95% CI: {metrics.get('ci_method') or 'Wilson score interval (older results file)'}",
        "SR pooled: successes / episodes over every C (episodes: ordered pairs of distinct cells, "
        "uniform); rows: bins of C, pooled within the bin (per C: metrics.per_distance in the "
        "results file).",
        f"{blind_label(blind)}: SR of the best agent that never looks (one fixed path per start) "
        f"under this distribution; {per_bin};",
        evaluated_note(blind),
        "norm. = (SR - blind) / (1 - blind): 0 = the blind optimum, 1 = perfect.",
    ]
    if not blind["exact"]:
        notes.append(
            f"the blind optimum is not known exactly here: no blind agent exceeds "
            f"{f4(blind.get('upper_mean'))} pooled; norm. is computed from the lower bound."
        )
    return f"{table(headers, rows)}\n" + "\n".join(notes)


def header_line(doc: Mapping[str, Any]) -> str:
    from agl_bench.core.protocol import Grid
    from agl_bench.core.tracks import track_from

    a, d, p = doc["agent"], doc["dataset"], doc["protocol"]
    grid = f"{p['grid']['rows']}x{p['grid']['cols']}"
    tags = " [privileged]" if a.get("privileged") else ""
    track = track_from(p)
    own = track.budget_for(Grid(int(p["grid"]["rows"]), int(p["grid"]["cols"])))
    budget = f"B={p['budget']}"
    if int(p["budget"]) != own:
        budget += f" (not the track's B={own})"
    return (
        f"agent {a['name']}{tags} | {d['manifest_id']} ({d['manifest_sha256'][:12]}) split "
        f"{d['split']} | track {track.label()} | grid {grid}, {budget}, {p['modality']} goals, "
        f"{p['trials']} trial(s), seeds {p['seeds']}"
    )


def trials_line(doc: Mapping[str, Any]) -> str:
    m = doc["metrics"]
    per = ", ".join(f"{t['sr']:.4f}" for t in m["trials"])
    line = f"SR per trial: {per}   mean {m['trial_sr_mean']:.4f} +- {m['trial_sr_std']:.4f} (std)"
    if len(m["trials"]) == 1 and not doc.get("agent", {}).get("stochastic", True):
        line += "   (one trial: the agent is deterministic, so more would repeat it; --trials N)"
    return line


# -- comparisons (``agl-bench show a.json b.json``) and budget sweeps ------------------------------
def _cell(m: Mapping[str, Any] | None) -> str:
    """``SR [low, high]`` of one metrics block, ``-`` when absent."""
    if not m:
        return "-"
    lo, hi = m.get("ci_low", m.get("sr_ci_low")), m.get("ci_high", m.get("sr_ci_high"))
    if lo is None or hi is None:
        return f3(m.get("sr"))
    return f"{f3(m['sr'])} [{f3(lo)}, {f3(hi)}]"


def _norm_cell(m: Mapping[str, Any]) -> str:
    norm = m.get("normalized")
    if norm is None:
        return "-"
    lo, hi = m.get("normalized_ci_low"), m.get("normalized_ci_high")
    if lo is None or hi is None:
        return f3(norm)
    return f"{f3(norm)} [{f3(lo)}, {f3(hi)}]"


def _agent_cell(doc: Mapping[str, Any]) -> str:
    from agl_bench.score.compare import agent_name, privileged

    return agent_name(doc) + (" [privileged]" if privileged(doc) else "")


def comparison_table(docs: Sequence[Mapping[str, Any]], names: Sequence[str]) -> str:
    """One table comparing results documents of one setting
    (:func:`agl_bench.score.compare.group_runs`):
    agents as rows; per C (or per bin of C, search track) the SR with its 95 % interval; the
    track's SR with its interval, the normalized score with its interval, SPL; then the exact
    random-walk and blind references as rows; footnotes on the interval and the blind."""
    from agl_bench.core.tracks import track_from
    from agl_bench.score.compare import setting_of

    first = docs[0]
    if len({setting_of(d) for d in docs}) > 1:
        from agl_bench.core.errors import AglError

        raise AglError("comparison_table needs runs of one setting; group them first")
    pooled = track_from(first.get("protocol")).pooled
    blind = blind_of(first)
    ref = first.get("reference") or {}
    if pooled:
        keys = list((first["metrics"].get("per_bin") or {}).keys())
        for d in docs[1:]:
            keys += [k for k in d["metrics"].get("per_bin") or {} if k not in keys]
        per_key, overall = "per_bin", "pooled SR [95% CI]"
        rw, rw_all = ref.get("random_walk_sr_bins") or {}, ref.get("random_walk_sr_pooled")
        bl = blind.get("bin_optimum") or blind.get("bins") or {}
        ev, ev_all = blind.get("evaluated_bins") or {}, blind.get("evaluated_mean")
        against_all = blind["against"].get("pooled")
    else:
        keys = [str(c) for c in first["protocol"]["distances"]]
        per_key, overall = "per_distance", "mean SR [95% CI]"
        rw = ref.get("random_walk_sr") or {}
        rw_all = sum(rw.values()) / len(rw) if rw else None
        bl = blind["sr"]
        ev, ev_all = blind.get("evaluated") or {}, blind.get("evaluated_mean")
        against_all = blind["against"].get("mean")
    rows: list[list[Any]] = []
    for doc, name in zip(docs, names, strict=True):
        m = doc["metrics"]
        per = m.get(per_key) or {}
        rows.append(
            [
                _agent_cell(doc),
                Path(name).name,
                doc["protocol"].get("trials", ""),
                m.get("n", ""),
                *[_cell(per.get(k)) for k in keys],
                _cell(m),
                _norm_cell(m),
                f3(m.get("spl")),
            ]
        )
    rows.append(
        ["random walk (exact)", "", "", "", *[f4(rw.get(k)) for k in keys], f4(rw_all), "", ""]
    )
    rows.append(
        [
            blind_label(blind),
            "",
            "",
            "",
            *[f4(bl.get(k)) for k in keys],
            f4(blind["mean"]),
            f3(_norm({"sr": blind["mean"]}, against_all)),
            "",
        ]
    )
    if ev_all is not None:
        rows.append(
            [
                evaluated_label(blind),
                "",
                "",
                "",
                *[f4(ev.get(k)) for k in keys],
                f4(ev_all),
                f3(_norm({"sr": ev_all}, against_all)),
                "",
            ]
        )
    headers = ["agent", "file", "trials", "n", *[f"C={k}" for k in keys], overall]
    headers += ["norm. [95% CI]", "SPL"]
    ci = first["metrics"].get("ci_method") or "Wilson score interval (older results file)"
    notes = [
        f"95% CI: {ci}",
        f"{blind_label(blind)}: SR of the best agent that never looks (one fixed path per start)"
        + (
            "; per bin, each bin's own blind optimum (an upper bound per bin);"
            if pooled and blind.get("bin_optimum")
            else ";"
        ),
        evaluated_note(blind),
        "norm. = (SR - blind) / (1 - blind): 0 = the blind optimum, 1 = perfect; overall, the "
        "normalized mean (SR - mean blind) / (1 - mean blind).",
    ]
    if any(_agent_cell(d).endswith("[privileged]") for d in docs):
        notes.append(
            "[privileged]: the agent reads state no observation holds (e.g. the goal's "
            "position); not a result of the task as posed."
        )
    return table(headers, rows, "ll" + "r" * (len(headers) - 2)) + "\n" + "\n".join(notes)


def sweep_rows(doc: Mapping[str, Any]) -> list[list[Any]]:
    """Rows of :func:`sweep_table`: B, n, SR, 95 % CI, random walk, blind, norm. per budget."""
    from agl_bench.score.reference import normalized

    rows = []
    for entry in doc["sweep"]:
        m = entry["metrics"]
        b = entry.get("blind_sr")
        ev = entry.get("blind_sr_evaluated")
        norm = entry.get("normalized", m.get("normalized"))
        against = max((float(v) for v in (b, ev) if v is not None), default=None)
        if norm is None and against is not None:
            norm = normalized(float(m["sr"]), against)
        rows.append(
            [
                entry["budget"],
                m.get("n", ""),
                f4(m["sr"]),
                f"[{f3(m.get('ci_low'))}, {f3(m.get('ci_high'))}]",
                f4(entry.get("random_walk_sr")),
                f4(b),
                f4(ev),
                f3(norm),
            ]
        )
    return rows


def sweep_table(doc: Mapping[str, Any]) -> str:
    """The table of one budget sweep (``agl-bench sweep``): one row per budget B at fixed C."""
    exact = all(e.get("blind_exact", True) for e in doc["sweep"])
    blind_header = blind_label({"exact": exact})
    headers = ["B", "n", "SR", "95% CI", "random walk (exact)", blind_header]
    headers += ["blind (these episodes)", "norm."]
    return (
        f"{table(headers, sweep_rows(doc))}\n"
        f"blind: the best agent that never looks, for episodes at C={doc['distance']} alone; "
        "blind (these episodes): the best blind policy for the evaluated episodes themselves "
        "('-' in older files); norm. = (SR - blind) / (1 - blind) with the larger of the two, "
        "'-' where blind = 1"
    )


def sweep_comparison_table(docs: Sequence[Mapping[str, Any]], names: Sequence[str]) -> str:
    """Budget sweeps of one setting side by side: agents as rows, ``SR [95% CI]`` per B, then
    the exact random-walk and blind references per B."""
    budgets: list[int] = []
    for doc in docs:
        budgets += [int(e["budget"]) for e in doc["sweep"] if int(e["budget"]) not in budgets]
    budgets.sort()
    rows: list[list[Any]] = []
    refs: dict[int, Mapping[str, Any]] = {}
    for doc, name in zip(docs, names, strict=True):
        by_b = {int(e["budget"]): e for e in doc["sweep"]}
        for b, e in by_b.items():
            refs.setdefault(b, e)
        row: list[Any] = [_agent_cell(doc), Path(name).name]
        rows.append(row + [_cell(by_b[b]["metrics"]) if b in by_b else "-" for b in budgets])
    rows.append(["random walk (exact)", ""] + [f4(refs[b].get("random_walk_sr")) for b in budgets])
    exact = all(r.get("blind_exact", True) for r in refs.values())
    label = blind_label({"exact": exact})
    rows.append([label, ""] + [f4(refs[b].get("blind_sr")) for b in budgets])
    headers = ["agent", "file", *[f"B={b}" for b in budgets]]
    return (
        f"{table(headers, rows, 'll' + 'r' * len(budgets))}\n"
        f"SR [95% CI] at C={docs[0]['distance']} per step budget B; blind: the best agent that "
        "never looks, for episodes at that C alone"
    )
