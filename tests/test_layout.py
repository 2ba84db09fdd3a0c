"""The package's import graph, walked from the source: module-level imports form no cycle, and
the core modules import no built-in agent, builder or leaderboard module at module level (only
the plug-in API, ``agl_bench.agents.base``, and the agent registry)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Installed package name -> repository folder (pyproject's package-dir).
FOLDERS = {
    "agl_bench": "agl_bench",
    "agl_bench.agents": "agents",
    "agl_bench.dataset_builders": "dataset_builders",
    "agl_bench.leaderboard": "leaderboard",
}
OUTER = ("agl_bench.agents", "agl_bench.dataset_builders", "agl_bench.leaderboard")
#: What the core may import from the outer packages at module level.
ALLOWED_DOWN = {"agl_bench.agents", "agl_bench.agents.base"}
#: Core modules that sit on top (the CLI and the API facade import everything).
TOP = ("agl_bench.cli", "agl_bench.cli_support", "agl_bench.api", "agl_bench.distributed")


def _modules() -> dict[str, Path]:
    out = {}
    for package, folder in FOLDERS.items():
        for path in (ROOT / folder).rglob("*.py"):
            if "checkpoints" in path.parts or "__pycache__" in path.parts:
                continue
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def _module_level_imports(path: Path, known: set[str]) -> set[str]:
    """Modules of this package imported when ``path`` is imported (not inside functions, not
    under ``if TYPE_CHECKING:``)."""
    found: set[str] = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        body = node.body if isinstance(node, ast.Try) else [node]
        for n in body:
            if isinstance(n, ast.Import):
                found.update(a.name for a in n.names)
            elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                found.add(n.module)
                found.update(f"{n.module}.{a.name}" for a in n.names)
    return {m for m in found if m in known}


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    return {m: _module_level_imports(p, known) - {m} for m, p in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_module_level_imports_have_no_cycle() -> None:
    graph = _graph()
    assert len(graph) > 80  # the walk found the package
    assert _cycles(graph) == []


def test_the_core_does_not_import_outer_packages_at_module_level() -> None:
    graph = _graph()
    core = [
        m
        for m in graph
        if m.startswith("agl_bench.") and not m.startswith(OUTER) and not m.startswith(TOP)
    ]
    upward = sorted(
        (m, d) for m in core for d in graph[m] if d.startswith(OUTER) and d not in ALLOWED_DOWN
    )
    assert upward == []


def test_the_walk_sees_a_cycle_and_an_upward_edge(tmp_path: Path) -> None:
    """The checks above can fail: a planted cycle and a planted upward edge are found."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert _cycles(graph) == [["a", "b", "c"]]
    known = {"agl_bench.agents.ppo", "agl_bench.errors"}
    planted = tmp_path / "_planted_import.py"
    planted.write_text("import json\nfrom agl_bench.agents.ppo import DEFAULTS\n")
    assert _module_level_imports(planted, known) == {"agl_bench.agents.ppo"}


def test_the_package_version_is_pyprojects() -> None:
    from agl_bench import __version__

    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    declared = re.search(r'(?m)^version = "([^"]+)"$', text)  # (tomllib: Python >= 3.11 only)
    assert declared is not None and declared.group(1) == __version__
    assert re.fullmatch(r"\d+\.\d+\.\d+", __version__)
