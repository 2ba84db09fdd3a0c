"""The leaderboard as one static HTML page: no server, no network, nothing outside the file.

* The data is the JSON view (:func:`agl_bench.leaderboard.views.build_view`) embedded in a
  ``<script type="application/json">`` element with ``<``, ``>``, ``&``, U+2028 and U+2029 written
  as ``\\uXXXX``, so no string in it can close the element.
* An inline script builds the sections, the sortable tables (click a header; again to reverse;
  verified rows carry a tier badge, evaluated, reproduced or self-reported, a ``norm.`` column
  when entries have a normalized score, an ``evaluated SR`` column when some were evaluated),
  the track's references (exact random walk, and the blind
  reference when entries carry one) and one per-C SR plot (inline SVG) per track, with the
  references drawn as grey lines. Every string from the board reaches the page through
  ``textContent`` or ``setAttribute``, never as markup, so a name holding HTML shows as text.
* A Content-Security-Policy allows only this page's own script and style (by their sha256): even
  a string that did become markup could not load anything or run a handler.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
from typing import Any

from agl_bench._version import __version__

_CSS = """
:root { --fg: #1d232b; --muted: #5b6673; --line: #d9dee4; --bg: #fbfcfd; --zebra: #f2f5f8;
  --verified: #2f7d4f; --privileged: #6b6f76; --reported: #a8661c; }
* { box-sizing: border-box; }
body { margin: 0; background: var(--bg); color: var(--fg);
  font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; }
header, main, footer { max-width: 1400px; margin: 0 auto; padding: 0 20px; }
header { padding-top: 28px; }
h1 { font-size: 26px; margin: 0 0 6px; }
h2 { font-size: 20px; margin: 0 0 2px; }
h3 { font-size: 15px; margin: 22px 0 8px; font-weight: 600; }
.lede, .desc, footer { color: var(--muted); }
.board-section { margin: 26px 0; padding: 4px 0 4px 16px; border-left: 4px solid var(--line); }
.board-section.verified { border-color: var(--verified); }
.board-section.privileged { border-color: var(--privileged); }
.board-section.reported { border-color: var(--reported); }
.badge { display: inline-block; font-size: 12px; padding: 1px 8px; border-radius: 10px;
  color: #fff; margin-left: 8px; vertical-align: 2px; }
.verified .badge { background: var(--verified); }
.privileged .badge { background: var(--privileged); }
.reported .badge { background: var(--reported); }
.scroll { overflow-x: auto; }
table.board { border-collapse: collapse; font-variant-numeric: tabular-nums; min-width: 60%; }
table.board th, table.board td { padding: 4px 8px; border-bottom: 1px solid var(--line);
  text-align: left; white-space: nowrap; }
table.board td.num, table.board th.num { text-align: right; }
table.board tbody tr:nth-child(even) { background: var(--zebra); }
table.board th button { font: inherit; font-weight: 600; color: inherit; background: none;
  border: 0; padding: 0; cursor: pointer; }
table.board th button::after { content: " \\2195"; color: #9aa3ad; }
table.board th[aria-sort="ascending"] button::after { content: " \\2191"; color: var(--fg); }
table.board th[aria-sort="descending"] button::after { content: " \\2193"; color: var(--fg); }
td .ci { display: block; color: var(--muted); font-size: 11px; line-height: 1.2; }
td.name { max-width: 320px; overflow: hidden; text-overflow: ellipsis; }
.plot { margin: 10px 0 4px; }
.plot svg { max-width: 100%; height: auto; }
.legend { list-style: none; padding: 0; margin: 4px 0 0; display: flex; flex-wrap: wrap;
  gap: 4px 16px; font-size: 13px; }
.legend svg { vertical-align: -2px; margin-right: 4px; }
.empty { font-style: italic; color: var(--muted); }
.tier { display: inline-block; font-size: 12px; padding: 0 7px; border-radius: 9px;
  border: 1px solid var(--line); }
.tier.reproduced { background: #e3f2e8; border-color: var(--verified); color: #1f5c39; }
.tier.evaluated { background: #d6ecff; border-color: #2f6fb0; color: #163f66; }
.tier.self-reported { background: #f4f5f7; color: var(--muted); }
.refs { color: var(--muted); font-size: 13px; margin: 6px 0 0; }
footer { padding-bottom: 40px; font-size: 13px; }
"""

_JS = """
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("board-data").textContent);
  var SVG = "http://www.w3.org/2000/svg";
  var PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
                 "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22"];

  function el(tag, attrs, text) {
    var node = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) { node.setAttribute(k, attrs[k]); });
    if (text !== undefined && text !== null) { node.textContent = String(text); }
    return node;
  }
  function svg(tag, attrs, text) {
    var node = document.createElementNS(SVG, tag);
    Object.keys(attrs || {}).forEach(function (k) { node.setAttribute(k, String(attrs[k])); });
    if (text !== undefined && text !== null) { node.textContent = String(text); }
    return node;
  }
  function fixed(x, digits) {
    return (x === null || x === undefined) ? "\\u2013" : Number(x).toFixed(digits);
  }
  function perC(entry, c) {
    if (entry.per_bin && entry.per_bin[String(c)]) { return entry.per_bin[String(c)]; }
    return entry.per_distance[String(c)] || null;
  }
  // Columns of a track: its distances C, or, for a pooled (search) track, its bins of C.
  function columnKeys(track) { return track.track.bins || track.track.distances; }
  function refPer(track, key) {
    var ref = track.reference || {};
    return track.track.bins ? ref[key + "_bins"] : ref[key];
  }
  function refMean(track, key) {
    var ref = track.reference || {};
    return track.track.bins ? ref[key + "_pooled"] : ref[key + "_mean"];
  }
  var citeNumber = {};
  data.citations.forEach(function (c, i) { citeNumber[c.key] = i + 1; });
  function cite(entry) { return "[" + (citeNumber[entry.citation.key] || "?") + "]"; }

  function isNum(x) { return typeof x === "number" && isFinite(x); }
  function columns(kind, distances, withNorm, withEval) {
    var cols = [{ key: "rank", label: "rank", num: true,
                  value: function (e) { return e.rank; },
                  text: function (e) { return e.rank === null ? "\\u2013" : e.rank; } },
                { key: "name", label: "name", num: false, cls: "name",
                  value: function (e) { return e.name.toLowerCase(); },
                  text: function (e) { return e.name; } }];
    if (kind !== "reported") {
      cols.push({ key: "agent", label: "agent", num: false,
                  value: function (e) { return e.agent.name.toLowerCase(); },
                  text: function (e) { return e.agent.name; } });
      cols.push({ key: "tier", label: "tier", num: false, tier: true,
                  value: function (e) { return e.tier || "self-reported"; },
                  text: function (e) { return e.tier || "self-reported"; } });
      if (withEval) {
        cols.push({ key: "evaluated", label: "evaluated SR", num: true,
                    value: function (e) { return e.evaluation ? e.evaluation.runs[0].sr : -1; },
                    text: function (e) {
                      if (!e.evaluation) { return "-"; }
                      return e.evaluation.runs.map(function (r) {
                        var out = e.evaluation.submitted_outside.indexOf(r.what) >= 0 ? " !" : "";
                        return fixed(r.sr, 3) + " [" + fixed(r.sr_ci_low, 3) + ", " +
                          fixed(r.sr_ci_high, 3) + "]" + out;
                      }).join("; ");
                    } });
      }
    }
    cols.push({ key: "sr", label: "SR", num: true,
                value: function (e) { return e.sr; },
                text: function (e) {
                  var s = fixed(e.sr, 4);
                  if (e.trials > 1 && e.trial_sr_std !== undefined) {
                    s += " \\u00b1 " + fixed(e.trial_sr_std, 3);
                  }
                  return s;
                } });
    if (kind !== "reported" && withNorm) {
      cols.push({ key: "normalized", label: "norm.", num: true,
                  value: function (e) { return isNum(e.normalized) ? e.normalized : null; },
                  text: function (e) { return isNum(e.normalized) ? fixed(e.normalized, 4)
                                                                  : "\u2013"; } });
    }
    distances.forEach(function (c) {
      cols.push({ key: "c" + c, label: "C=" + c, num: true, perC: c,
                  value: function (e) { var m = perC(e, c); return m ? m.sr : null; } });
    });
    if (kind === "reported") {
      cols.push({ key: "source", label: "source", num: false,
                  value: function (e) { return cite(e) + " " + e.citation.source; },
                  text: function (e) { return cite(e) + " " + e.citation.source; } });
    } else {
      cols.push({ key: "trials", label: "trials", num: true,
                  value: function (e) { return e.trials; },
                  text: function (e) { return e.trials; } });
      cols.push({ key: "n", label: "n", num: true,
                  value: function (e) { return e.n; },
                  text: function (e) { return e.n; } });
      cols.push({ key: "submitted", label: "submitted", num: false,
                  value: function (e) { return e.submitted; },
                  text: function (e) { return String(e.submitted).slice(0, 10); } });
      cols.push({ key: "results", label: "results", num: false,
                  value: function (e) { return e.results_sha256; },
                  text: function (e) { return String(e.results_sha256).slice(0, 8); } });
    }
    return cols;
  }

  function cell(col, entry) {
    var td = el("td", { "class": (col.num ? "num " : "") + (col.cls || "") });
    if (col.perC !== undefined) {
      var m = perC(entry, col.perC);
      td.appendChild(el("span", { "class": "sr" }, m ? fixed(m.sr, 4) : "\\u2013"));
      if (m && m.ci_low !== undefined) {
        td.appendChild(el("span", { "class": "ci" },
                          "[" + fixed(m.ci_low, 3) + ", " + fixed(m.ci_high, 3) + "]"));
      }
    } else if (col.tier) {
      var tier = String(col.text(entry));
      td.appendChild(el("span", { "class": "tier " + tier }, tier));
    } else {
      td.textContent = String(col.text(entry));
    }
    if (col.key === "name") { td.setAttribute("title", entry.name); }
    return td;
  }

  function compare(a, b, dir) {
    if (a === b) { return 0; }
    if (a === null || a === undefined) { return 1; }
    if (b === null || b === undefined) { return -1; }
    var r = a < b ? -1 : 1;
    return dir === "ascending" ? r : -r;
  }

  function sortable(table, cols, rows) {
    var ths = table.querySelectorAll("thead th");
    cols.forEach(function (col, i) {
      ths[i].querySelector("button").addEventListener("click", function () {
        var now = ths[i].getAttribute("aria-sort");
        var dir = now === "ascending" ? "descending" : "ascending";
        ths.forEach(function (th) { th.setAttribute("aria-sort", "none"); });
        ths[i].setAttribute("aria-sort", dir);
        rows.sort(function (x, y) {
          return compare(col.value(x.entry), col.value(y.entry), dir) || x.order - y.order;
        });
        var body = table.tBodies[0];
        rows.forEach(function (r) { body.appendChild(r.tr); });
      });
    });
  }

  function table(kind, track) {
    var withNorm = track.entries.some(function (e) { return isNum(e.normalized); });
    var withEval = track.entries.some(function (e) { return e.evaluation; });
    var cols = columns(kind, columnKeys(track), withNorm, withEval);
    var t = el("table", { "class": "board", "data-kind": kind });
    var head = el("tr");
    cols.forEach(function (col) {
      var th = el("th", { "class": col.num ? "num" : "", "scope": "col",
                          "data-key": col.key,
                          "aria-sort": col.key === "rank" ? "ascending" : "none" });
      th.appendChild(el("button", { "type": "button" }, col.label));
      head.appendChild(th);
    });
    t.appendChild(el("thead")).appendChild(head);
    var body = t.appendChild(el("tbody"));
    var rows = track.entries.map(function (entry, order) {
      var tr = el("tr", { "data-id": entry.id });
      cols.forEach(function (col) { tr.appendChild(cell(col, entry)); });
      body.appendChild(tr);
      return { entry: entry, tr: tr, order: order };
    });
    sortable(t, cols, rows);
    return t;
  }

  function refText(track) {
    var ref = track.reference || {};
    var distances = columnKeys(track);
    var pooled = track.track.bins ? " pooled" : "";
    function values(per, mean) {
      var parts = distances.filter(function (c) { return isNum(per[String(c)]); })
        .map(function (c) { return "C=" + c + " " + fixed(per[String(c)], 4); });
      return (isNum(mean) ? fixed(mean, 4) + pooled + " (" + parts.join(", ") + ")"
                          : parts.join(", "));
    }
    var out = [];
    var rw = refPer(track, "random_walk_sr");
    if (rw) {
      out.push("random walk (exact) SR " + values(rw, refMean(track, "random_walk_sr")));
    }
    var bl = refPer(track, "blind_sr");
    if (bl) {
      var kind = ref.blind_exact === true ? "exact"
               : (ref.blind_exact === false ? "lower bound" : "from results");
      out.push("blind (" + kind + ") SR " + values(bl, refMean(track, "blind_sr")));
    }
    var text = out.length ? "References: " + out.join("; ") + "." : "";
    if (ref.ci_method) { text += (text ? " " : "") + "Intervals: " + ref.ci_method + "."; }
    return text;
  }

  function plot(kind, track) {
    var distances = columnKeys(track);
    var W = 560, H = 250, L = 46, R = 16, T = 12, B = 40;
    var box = el("div", { "class": "plot" });
    var s = svg("svg", { viewBox: "0 0 " + W + " " + H, width: W, height: H, role: "img" });
    s.appendChild(svg("title", {}, "SR per distance C: " + track.label));
    function x(i) {
      return distances.length < 2 ? (L + W - R) / 2
                                  : L + i * (W - L - R) / (distances.length - 1);
    }
    function y(v) { return T + (1 - v) * (H - T - B); }
    [0, 0.25, 0.5, 0.75, 1].forEach(function (v) {
      s.appendChild(svg("line", { x1: L, x2: W - R, y1: y(v), y2: y(v), stroke: "#e3e7ec" }));
      s.appendChild(svg("text", { x: L - 6, y: y(v) + 4, "text-anchor": "end",
                                  "font-size": 11, fill: "#5b6673" }, v.toFixed(2)));
    });
    distances.forEach(function (c, i) {
      s.appendChild(svg("text", { x: x(i), y: H - B + 16, "text-anchor": "middle",
                                  "font-size": 11, fill: "#5b6673" }, "C=" + c));
    });
    s.appendChild(svg("text", { x: (L + W - R) / 2, y: H - 6, "text-anchor": "middle",
                                "font-size": 12, fill: "#1d232b" }, "start-to-goal distance C"));
    s.appendChild(svg("text", { x: 12, y: (T + H - B) / 2, "text-anchor": "middle",
                                "font-size": 12, fill: "#1d232b",
                                transform: "rotate(-90 12 " + (T + H - B) / 2 + ")" }, "SR"));
    var legend = el("ul", { "class": "legend" });
    [["random_walk_sr", "random walk (exact)", "2 3"], ["blind_sr", "blind reference", "6 3"]]
      .forEach(function (spec) {
        var values = refPer(track, spec[0]);
        if (!values) { return; }
        var pts = [];
        distances.forEach(function (c, i) {
          if (isNum(values[String(c)])) { pts.push(x(i) + "," + y(values[String(c)])); }
        });
        if (!pts.length) { return; }
        var g = svg("g", { "class": "reference" });
        g.appendChild(svg("title", {}, spec[1]));
        g.appendChild(svg("polyline", { points: pts.join(" "), fill: "none", stroke: "#8a939d",
                                        "stroke-width": 1.5, "stroke-dasharray": spec[2] }));
        s.appendChild(g);
        var item = el("li");
        var sw = svg("svg", { width: 18, height: 10 });
        sw.appendChild(svg("line", { x1: 0, x2: 18, y1: 5, y2: 5, stroke: "#8a939d",
                                     "stroke-width": 2, "stroke-dasharray": spec[2] }));
        item.appendChild(sw);
        item.appendChild(document.createTextNode(spec[1]));
        legend.appendChild(item);
      });
    track.entries.forEach(function (entry, k) {
      var color = PALETTE[k % PALETTE.length];
      var g = svg("g", { "class": "series" });
      g.appendChild(svg("title", {}, entry.name));
      var pts = [];
      distances.forEach(function (c, i) {
        var m = perC(entry, c);
        if (!m) { return; }
        pts.push(x(i) + "," + y(m.sr));
        if (m.ci_low !== undefined) {
          g.appendChild(svg("line", { x1: x(i), x2: x(i), y1: y(m.ci_low), y2: y(m.ci_high),
                                      stroke: color, "stroke-width": 1.2, opacity: 0.6 }));
        }
        g.appendChild(svg("circle", { cx: x(i), cy: y(m.sr), r: 3, fill: color }));
      });
      var line = { points: pts.join(" "), fill: "none", stroke: color, "stroke-width": 2 };
      if (kind === "reported") { line["stroke-dasharray"] = "5 3"; }
      g.insertBefore(svg("polyline", line), g.firstChild.nextSibling);
      s.appendChild(g);
      var item = el("li");
      var sw = svg("svg", { width: 18, height: 10 });
      sw.appendChild(svg("line", { x1: 0, x2: 18, y1: 5, y2: 5, stroke: color,
                                   "stroke-width": 3,
                                   "stroke-dasharray": kind === "reported" ? "5 3" : "none" }));
      item.appendChild(sw);
      item.appendChild(document.createTextNode(entry.name));
      legend.appendChild(item);
    });
    box.appendChild(s);
    box.appendChild(legend);
    return box;
  }

  var app = document.getElementById("app");
  var f = data.filters;
  var parts = [];
  if (f.dataset) { parts.push("dataset " + f.dataset); }
  if (f.modality) { parts.push(f.modality + " goals"); }
  document.getElementById("filters").textContent =
    parts.length ? "Filtered to " + parts.join(", ") + "." : "";
  data.sections.forEach(function (section) {
    var sec = el("section", { id: "section-" + section.kind,
                              "class": "board-section " + section.kind });
    var h2 = el("h2", {}, section.title);
    h2.appendChild(el("span", { "class": "badge" }, section.kind));
    sec.appendChild(h2);
    sec.appendChild(el("p", { "class": "desc" }, section.description));
    if (!section.tracks.length) {
      sec.appendChild(el("p", { "class": "empty" },
        section.kind === "verified"
          ? "No entries yet; add one with agl-bench submit RESULTS.json."
          : "No entries."));
    }
    section.tracks.forEach(function (track) {
      var div = el("div", { "class": "track" });
      div.appendChild(el("h3", {}, track.label));
      var scroll = el("div", { "class": "scroll" });
      scroll.appendChild(table(section.kind, track));
      div.appendChild(scroll);
      var refLine = refText(track);
      if (refLine) { div.appendChild(el("p", { "class": "refs" }, refLine)); }
      div.appendChild(plot(section.kind, track));
      sec.appendChild(div);
    });
    app.appendChild(sec);
  });
  var refs = document.getElementById("references");
  data.citations.forEach(function (c) {
    refs.appendChild(el("li", { id: "ref-" + citeNumber[c.key] }, c.text));
  });
  document.documentElement.setAttribute("data-ready", "1");
})();
"""


def script_json(obj: Any) -> str:
    """JSON that is safe inside ``<script type="application/json">`` (and any HTML text)."""
    text = json.dumps(obj, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    for ch, esc in (
        ("&", "\\u0026"),
        ("<", "\\u003c"),
        (">", "\\u003e"),
        ("\u2028", "\\u2028"),
        ("\u2029", "\\u2029"),
    ):
        text = text.replace(ch, esc)
    return text


def _sha256_source(text: str) -> str:
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return "'sha256-" + base64.b64encode(digest).decode("ascii") + "'"


def render_html(view: dict[str, Any]) -> str:
    """One self-contained HTML page of a view (see :func:`~.views.build_view`)."""
    title = html.escape(str(view["title"]))
    csp = (
        f"default-src 'none'; script-src {_sha256_source(_JS)}; "
        f"style-src {_sha256_source(_CSS)}; img-src data:; base-uri 'none'; form-action 'none'"
    )
    ranking = html.escape(str(view["ranking"]))
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{html.escape(csp, quote=False)}">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="agl-bench {html.escape(__version__)}">
<title>{title}</title>
<style>{_CSS}</style>
</head>
<body>
<header>
<h1>{title}</h1>
<p class="lede">Active geo-localization: success ratio (SR) per start-to-goal distance C.
Ranked by {ranking}. Verified entries carry 95 % intervals; &plusmn; is the standard
deviation over trials. Click a column header to sort; click again to reverse.</p>
<p id="filters"></p>
</header>
<main id="app"><noscript><p>This page draws its tables with JavaScript. <code>agl-bench
leaderboard --format md</code> prints the same content without it.</p></noscript></main>
<footer>
<p>Verified entries were recomputed by agl-bench from their per-episode records. Their tier says
more: <em>evaluated</em> entries were evaluated by the board's keeper, isolated and checked, on
private episodes (their SR and interval are shown beside the submitted one, with ! where the
submitted SR lies outside it); <em>reproduced</em> entries were re-run by agl-bench, and every
per-episode record was identical; <em>self-reported</em> entries were not re-run (their records
are consistent and legal, but nothing shows the agent produced them). Privileged
entries read the goal position and are upper bounds, not methods. Reported entries are copied from
the papers below and were not recomputed.</p>
<ol id="references"></ol>
<p>Generated by agl-bench {html.escape(__version__)}.</p>
</footer>
<script type="application/json" id="board-data">{script_json(view)}</script>
<script>{_JS}</script>
</body>
</html>
"""
