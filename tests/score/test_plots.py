"""``agl-bench plot`` / :func:`agl_bench.score.render.plot_results`: real PNG / PDF / SVG files, one
panel per setting, privileged runs dashed, exact reference lines, sweep plots."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
from PIL import Image

from agl_bench.app.cli import main
from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid
from agl_bench.data.manifest import Manifest
from agl_bench.run.runner import run_agent
from agl_bench.score import render
from agl_bench.score.reference import blind_reference, random_walk_sr
from agl_bench.score.results import write_results

SVG = "{http://www.w3.org/2000/svg}"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, manifest_path: Path) -> dict[str, Path]:
    """Results files on the small 5x5 world: random (B=10, twice), oracle, random at B=12 and
    random with text goals."""
    from agl_bench.data.manifest import load_manifest

    m = load_manifest(manifest_path)
    root = tmp_path_factory.mktemp("plot-runs")
    docs = {
        "random.json": run_agent("random", m, trials=1),
        "random-seed7.json": run_agent("random", m, trials=1, seed=7),
        "oracle.json": run_agent("oracle", m),
        "random-b12.json": run_agent("random", m, trials=1, budget=12),
        "random-text.json": run_agent("random", m, trials=1, modality="text"),
    }
    for name, doc in docs.items():
        write_results(root / name, doc)
    return {name: root / name for name in docs}


def _svg_texts(path: Path) -> list[str]:
    root = ET.parse(path).getroot()
    return ["".join(t.itertext()) for t in root.iter(f"{SVG}text")]


def test_the_extension_picks_the_format(runs: dict[str, Path], tmp_path: Path, capsys) -> None:
    files = [str(runs["random.json"]), str(runs["oracle.json"])]
    for name in ("sr.pdf", "sr.svg", "sr.png"):
        assert main(["plot", *files, "--out", str(tmp_path / name)]) == 0
    assert "(pdf, 300 dpi)" in capsys.readouterr().out
    assert (tmp_path / "sr.pdf").read_bytes()[:5] == b"%PDF-"
    root = ET.parse(tmp_path / "sr.svg").getroot()
    assert root.tag == f"{SVG}svg"
    with Image.open(tmp_path / "sr.png") as png:
        assert png.format == "PNG"
        assert png.info["dpi"] == pytest.approx((300, 300), abs=0.01)
    assert main(["plot", *files, "--out", str(tmp_path / "lo.png"), "--dpi", "72"]) == 0
    with Image.open(tmp_path / "lo.png") as png:
        assert png.info["dpi"] == pytest.approx((72, 72), abs=0.01)
        small = png.size
    with Image.open(tmp_path / "sr.png") as png:  # same figure, 300/72 as many pixels per side
        assert png.size[0] / small[0] == pytest.approx(300 / 72, rel=0.02)


def test_an_unknown_extension_is_refused(runs: dict[str, Path], tmp_path: Path, capsys) -> None:
    out = tmp_path / "sr.jpg"
    assert main(["plot", str(runs["random.json"]), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "sr.jpg" in err and ".png, .pdf, .svg" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []
    assert main(["plot", str(runs["random.json"]), "--out", str(tmp_path / "sr")]) == 1
    assert "no extension" in capsys.readouterr().err
    assert main(["plot", str(runs["random.json"]), "--out", str(tmp_path / "a.png"), "--dpi", "0"])
    assert "--dpi=0 is outside" in capsys.readouterr().err


def test_other_settings_get_their_own_panels(runs: dict[str, Path], tmp_path: Path, capsys) -> None:
    files = [runs[n] for n in ("random.json", "oracle.json", "random-b12.json", "random-text.json")]
    out = tmp_path / "panels.svg"
    assert main(["plot", *map(str, files), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "differ in budget, goal modality" in err and "3 panels" in err
    assert "(c) " in err and "text goals" in err
    texts = _svg_texts(out)
    titles = [t for t in texts if t.startswith("(")]
    assert [t[:3] for t in titles] == ["(a)", "(b)", "(c)"]
    assert any("B=12" in t for t in texts) and any("comparable within a panel" in t for t in texts)
    report = render.plot_results(files[:2], tmp_path / "one.png")
    assert len(report.panels) == 1 and report.note is None


def test_identical_labels_are_told_apart(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "two.svg"
    render.plot_results([runs["random.json"], runs["random-seed7.json"]], out, reference=False)
    labels = [t for t in _svg_texts(out) if t.startswith("random")]
    assert len(labels) == 2 and len(set(labels)) == 2
    assert "(random.json)" in labels[0] and "(random-seed7.json)" in labels[1]
    assert render.plot_results([runs["random.json"]], out).panels  # one run: the agent alone
    assert any(t.startswith("random (SR") for t in _svg_texts(out))


def _captured(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    figures: list[Any] = []
    real = render._save_figure

    def keep(fig: Any, path: Any, fmt: str = "png", dpi: int = 300) -> None:
        drawn = []  # (legend label, data line): error-bar runs and reference lines, in order
        for ax in fig.axes:
            drawn += [(c.get_label(), c.lines[0]) for c in ax.containers]
            drawn += [(ln.get_label(), ln) for ln in ax.get_lines() if ln.get_label()[0] != "_"]
        figures.append(drawn)
        real(fig, path, fmt, dpi)

    monkeypatch.setattr(render, "_save_figure", keep)
    return figures


def test_privileged_runs_are_dashed_and_labelled(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    figures = _captured(monkeypatch)
    render.plot_results([runs["random.json"], runs["oracle.json"]], tmp_path / "p.png")
    labels = [label for label, _ in figures[0]]
    lines = dict(figures[0])
    assert labels[:2] == [
        "random (SR " + _sr(runs["random.json"]) + ")",
        "oracle [privileged] (SR 1.000)",
    ]
    assert lines[labels[1]].get_linestyle() == "--" and lines[labels[0]].get_linestyle() == "-"


def test_reference_lines_are_the_exact_values(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    figures = _captured(monkeypatch)
    render.plot_results([runs["random.json"], runs["random-b12.json"]], tmp_path / "r.pdf")
    grid, cs = Grid.square(5), (4, 5, 6, 7, 8)
    by_panel: list[dict[str, Any]] = []
    for label, line in figures[0]:
        if label in ("random walk (exact)", "blind optimum (exact)"):
            if not by_panel or label in by_panel[-1]:
                by_panel.append({})
            by_panel[-1][label] = line
    assert len(by_panel) == 2
    for panel, budget in zip(by_panel, (10, 12), strict=True):
        walk = panel["random walk (exact)"]
        assert list(walk.get_xdata()) == list(cs)
        walk_sr = random_walk_sr(grid, budget, cs)
        exact = [walk_sr[c] for c in cs]
        assert list(walk.get_ydata()) == pytest.approx(exact, abs=1e-6)
        blind = blind_reference(grid, budget, cs)
        assert list(panel["blind optimum (exact)"].get_ydata()) == pytest.approx(
            [blind.sr[c] for c in cs], abs=1e-6
        )
    # 5x5, B=10: the blind optimum of the paper track, 0.4833 at C=4 and 1.0 at C=7 and 8.
    assert by_panel[0]["blind optimum (exact)"].get_ydata()[0] == pytest.approx(0.483333)
    render.plot_results([runs["random.json"]], tmp_path / "n.png", reference=False)
    assert [label for label, _ in figures[1]] == [f"random (SR {_sr(runs['random.json'])})"]


def _sr(path: Path) -> str:
    return f"{json.loads(path.read_text())['metrics']['sr']:.3f}"


def test_a_sweep_plot(
    manifest: Manifest, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    sweeps = []
    for agent in ("random", "oracle"):
        out = tmp_path / f"{agent}-sweep.json"
        argv = ["sweep", "--agent", agent, "--distance", "5", "--manifest", str(manifest.path)]
        assert main([*argv, "--trials", "1", "--offsets", "0,2,4", "--out", str(out)]) == 0
        sweeps.append(out)
    doc = json.loads(sweeps[0].read_text())
    assert doc["kind"] == "agl-bench sweep" and doc["dataset"]["manifest_sha256"] == manifest.sha256
    assert doc["protocol"]["grid"] == {"rows": 5, "cols": 5} and "budget" not in doc["protocol"]
    capsys.readouterr()
    figures = _captured(monkeypatch)
    assert main(["plot", *map(str, sweeps), "--out", str(tmp_path / "sweep.pdf")]) == 0
    assert (tmp_path / "sweep.pdf").read_bytes()[:4] == b"%PDF"
    lines = dict(figures[0])
    random = next(line for label, line in lines.items() if label.startswith("random"))
    assert [round(x) for x in random.get_xdata()] == [5, 7, 9]
    assert list(random.get_ydata()) == [e["metrics"]["sr"] for e in doc["sweep"]]
    walk = lines["random walk (exact)"]
    grid = Grid.square(5)
    assert list(walk.get_ydata()) == pytest.approx(
        [random_walk_sr(grid, b, (5,))[5] for b in (5, 7, 9)], abs=1e-6
    )
    assert lines["oracle [privileged]"].get_linestyle() == "--"
    # a sweep beside a results file: two panels, never one axes
    results = tmp_path / "r.json"
    write_results(results, run_agent("random", manifest, trials=1))
    assert main(["plot", str(sweeps[0]), str(results), "--out", str(tmp_path / "mix.png")]) == 0
    assert "file kind" in capsys.readouterr().err


def test_plot_results_takes_documents_and_refuses_bad_input(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    doc = json.loads(runs["random.json"].read_text())
    report = render.plot_results(doc, tmp_path / "d.svg", dpi=150)
    assert (report.format, report.dpi, report.path) == ("svg", 150, tmp_path / "d.svg")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"kind": "agl-bench sweep", "sweep": []}))
    with pytest.raises(AglError, match=r"bad\.json is a sweep file without entries"):
        render.plot_results([bad], tmp_path / "x.png")
    with pytest.raises(AglError, match="at least one"):
        render.plot_results([], tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()
