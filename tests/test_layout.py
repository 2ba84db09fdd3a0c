"""The package's import graph, walked from the source: the folders are layers and every import,
at module level or inside a function, points down or sideways, never up; module-level imports
form no cycle."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "agl_bench"

#: The layers, bottom first. A module may import its own layer and the ones before it.
LAYERS = (
    ("agl_bench._version", "agl_bench.core"),
    ("agl_bench.data",),
    ("agl_bench.score",),
    ("agl_bench.worlds",),
    ("agl_bench.encoders",),
    ("agl_bench.agent_api",),
    ("agl_bench.run",),
    ("agl_bench.agents",),
    ("agl_bench.dataset_builders",),
    ("agl_bench.leaderboard",),
    ("agl_bench.distributed",),
    ("agl_bench.app",),
)
#: Outside the layers: the package root (registers the environment, exports the API lazily) and
#: the old import paths' aliases.
OUTSIDE = ("agl_bench", "agl_bench._moved")


def _rank(module: str) -> int:
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    raise AssertionError(f"{module} is in no layer: add its folder to LAYERS")


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        if "checkpoints" in path.parts or "__pycache__" in path.parts:
            continue
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(name: str, known: set[str]) -> str:
    """The module an imported name belongs to (``a.b.c`` where ``c`` is a function of ``a.b``)."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name


def _imports(path: Path, known: set[str], *, module_level: bool) -> set[str]:
    """Modules of this package that ``path`` imports: at module level only (what importing it
    runs, without ``if TYPE_CHECKING:`` blocks), or anywhere in it."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    if module_level:
        nodes: list[ast.AST] = []
        for node in tree.body:
            nodes.extend(node.body if isinstance(node, ast.Try) else [node])
    else:
        nodes = list(ast.walk(tree))
    found: set[str] = set()
    for n in nodes:
        if isinstance(n, ast.Import):
            found.update(_resolve(a.name, known) for a in n.names)
        elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
            found.update(_resolve(f"{n.module}.{a.name}", known) for a in n.names)
    return found & known


def _graph(*, module_level: bool) -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    return {m: _imports(p, known, module_level=module_level) - {m} for m, p in modules.items()}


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


def _upward(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted(
        (m, d)
        for m, deps in graph.items()
        if m not in OUTSIDE
        for d in deps
        if d not in OUTSIDE and _rank(d) > _rank(m)
    )


def test_every_module_is_in_a_layer() -> None:
    graph = _graph(module_level=True)
    assert len(graph) > 90  # the walk found the package
    for m in graph:
        if m not in OUTSIDE:
            _rank(m)


def test_no_import_points_up_a_layer() -> None:
    assert _upward(_graph(module_level=False)) == []


def test_the_root_imports_only_what_it_registers() -> None:
    """Importing any module runs ``agl_bench/__init__``: it may import the environment (to
    register it) and the aliases, nothing else at module level."""
    graph = _graph(module_level=True)
    assert graph["agl_bench"] <= {"agl_bench._version", "agl_bench._moved", "agl_bench.run.env"}


def test_module_level_imports_have_no_cycle() -> None:
    assert _cycles(_graph(module_level=True)) == []


def test_the_walk_sees_a_cycle_and_an_upward_edge(tmp_path: Path) -> None:
    """The checks above can fail: a planted cycle, a planted upward edge inside a function."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]
    known = {"agl_bench.agents.ppo", "agl_bench.core.errors"}
    planted = tmp_path / "_planted_import.py"
    planted.write_text(
        "import json\nfrom agl_bench.core.errors import AglError\n\n"
        "def f():\n    from agl_bench.agents.ppo import DEFAULTS\n"
    )
    assert _imports(planted, known, module_level=True) == {"agl_bench.core.errors"}
    found = _imports(planted, known, module_level=False)
    assert found == {"agl_bench.core.errors", "agl_bench.agents.ppo"}
    assert _upward({"agl_bench.core.errors": found}) == [
        ("agl_bench.core.errors", "agl_bench.agents.ppo")
    ]


def test_old_import_paths_still_work_with_a_deprecation_warning() -> None:
    """Every moved module imports from its old path as the very same module object, with a
    DeprecationWarning naming the new path; ``agl_bench.evaluate`` / ``agl_bench.reference``
    stay the API functions."""
    code = textwrap.dedent(
        """
        import importlib, json, warnings
        import agl_bench
        from agl_bench._moved import MOVED
        out = {}
        for old, new in MOVED.items():
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                module = importlib.import_module(old)
            messages = [str(w.message) for w in caught if w.category is DeprecationWarning]
            out[old] = [module is importlib.import_module(new), any(new in m for m in messages)]
        from agl_bench import tracks
        out["from-import"] = [tracks is importlib.import_module("agl_bench.core.tracks"), True]
        out["api"] = [callable(agl_bench.evaluate) and callable(agl_bench.reference), True]
        print(json.dumps(out))
        """
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    assert len(got) == 29
    bad = {k: v for k, v in got.items() if v != [True, True]}
    assert not bad, bad


def test_the_manifest_goes_down_the_layers_without_coming_back() -> None:
    """``tools/call_path.py``: the manifest ``agl_bench.evaluate`` is given goes runner -> spec
    -> evaluator -> areas and never back to a module it has left (the checkout before the
    layered folders went back once: runner -> evaluate -> runner's episode choice -> evaluate)."""
    tool = Path(__file__).resolve().parents[1] / "tools" / "call_path.py"
    done = subprocess.run([sys.executable, str(tool), "--json"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    assert got["returns"] == 0, got["sequence"]
    assert got["sequence"][0] == "agl_bench.run.runner" and got["modules"] <= 4


def test_the_tests_mirror_the_package() -> None:
    """Every test folder is named after the package folder it tests (``adversarial`` holds the
    attacks, which cross layers); no core test lies loose in ``tests/`` but this one."""
    package = {p.name for p in (ROOT / "agl_bench").iterdir() if (p / "__init__.py").is_file()}
    folders = {p.name for p in (ROOT / "tests").iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders - package == {"adversarial"}, folders - package
    loose = sorted(p.name for p in (ROOT / "tests").glob("test_*.py"))
    assert loose == ["test_layout.py"], loose


@pytest.mark.slow
def test_the_wheel_holds_every_shipped_file(tmp_path: Path) -> None:
    """A wheel (not only an editable install) carries every checkpoint, weight and schema the
    package ships: the search track's checkpoints (``checkpoints/search/<agent>/``) were left out
    by the old one-level patterns. And it holds one top-level package."""
    import zipfile

    pytest.importorskip("setuptools")
    listed = subprocess.run(
        ["git", "ls-files"], capture_output=True, text=True, cwd=ROOT
    ).stdout.split()
    if not listed:
        pytest.skip("not a git checkout: nothing to compare the wheel with")
    # A copy of the tracked files: a build folder left in the checkout would hide a pattern
    # that misses files (setuptools reuses build/lib).
    src = tmp_path / "src"
    for rel in listed:
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            (src / rel).write_bytes((ROOT / rel).read_bytes())
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path),
            str(src),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (wheel,) = tmp_path.glob("agl_bench-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = [
        p
        for p in listed
        if p.startswith("agl_bench/") and p.endswith((".json", ".safetensors", ".py", "py.typed"))
    ]
    missing = [p for p in shipped if p not in names]
    assert not missing, missing[:10]
    tops = {n.split("/", 1)[0] for n in names if not n.split("/", 1)[0].endswith(".dist-info")}
    assert tops == {"agl_bench"}, tops
