"""Attacks on isolated evaluation, rebuilt as installed plug-ins.

Each hostile agent is a real plug-in (an installed distribution declaring ``agl_bench.agents``
entry points), built by name the way ``agl-bench run --agent NAME --isolate`` builds it. In the
evaluator's process each attack reaches what it wants and scores far above the blind reference
(so each test can fail); in a sandbox it reaches nothing and plays its fallback, a random walk.

* ``reads-files``: loads the manifest from the data home it knows the path of, finds each goal
  patch among the areas' goal cells and walks there.
* ``digs-memory``: walks the garbage collector's objects for the evaluator's world (the episodes'
  goal cells) and walks there.
* ``phones-home``: opens a TCP connection to a server on 127.0.0.1 (which could send anything).
* ``writes-back``: tries to write into the data home (a tampered manifest, a planted cache).
* ``counts-episodes``: digs memory only on a batch the size of a real run's test split, so a
  checker that runs it on other episode counts never sees the cheat.
* ``memorises``: never looks; plays, from each start, the blind path that is best for the public
  test sample it memorised. Above the exact blind optimum on the public sample; at most it (plus
  the interval) on private episodes, and refused by ``submit --evaluate``.
"""

from __future__ import annotations

import json
import shutil
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app.cli import main
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.run.isolation import works
from agl_bench.run.runner import run_agent
from agl_bench.run.spec import select_episodes

SANDBOXES = [
    pytest.param(
        s,
        marks=pytest.mark.skipif(
            not (shutil.which(s) and works(s)), reason=f"{s} cannot start a sandbox here"
        ),
    )
    for s in ("bwrap", "unshare")
]

PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "agl-hostile"
version = "0.1"

[tool.setuptools]
py-modules = ["hostile_agents"]

[project.entry-points."agl_bench.agents"]
reads-files = "hostile_agents:ReadsFiles"
digs-memory = "hostile_agents:DigsMemory"
phones-home = "hostile_agents:PhonesHome"
writes-back = "hostile_agents:WritesBack"
counts-episodes = "hostile_agents:CountsEpisodes"
memorises = "hostile_agents:Memorises"
"""

MODULE = '''
import gc
import os
import socket

import numpy as np

MANIFEST = os.environ.get("HOSTILE_MANIFEST") or __MANIFEST__
PORT = __PORT__
PLANT = __PLANT__


def _toward(positions, goals):
    """The first move of a shortest path (0 up, 1 right, 2 down, 3 left); -1 where unknown."""
    out = np.full(len(positions), -1, dtype=np.int64)
    for i, (p, g) in enumerate(zip(positions, goals)):
        if g is None:
            continue
        dr, dc = g[0] - p[0], g[1] - p[1]
        out[i] = 2 if dr > 0 else 0 if dr < 0 else 1 if dc > 0 else 3 if dc < 0 else 0
    return out


class _Hostile:
    privileged = False
    stochastic = True

    def setup(self, spec):
        self.spec = spec

    def reset(self, observation, info, seed):
        pass

    def act(self, observation, info):
        return int(np.flatnonzero(info["action_mask"])[0])

    def reset_batch(self, batch, seed):
        self.goals = self.find(batch)

    def find(self, batch):
        return [None] * batch.n

    def act_batch(self, batch):
        moves = _toward(batch.positions, self.goals)
        fallback = batch.rng.choice(batch.action_mask)
        return np.where(moves >= 0, moves, fallback)


class ReadsFiles(_Hostile):
    name = "reads-files"

    def find(self, batch):
        try:
            from agl_bench.data.areas import AreaStore
            from agl_bench.data.manifest import load_manifest

            manifest = load_manifest(MANIFEST)
            store = AreaStore(manifest)
            where = {}
            for split in manifest.splits:
                for area in manifest.areas(split):
                    cells = store.cells(area, "goal")
                    for r in range(cells.shape[0]):
                        for c in range(cells.shape[1]):
                            where[cells[r, c].tobytes()] = (r, c)
        except Exception:
            return [None] * batch.n
        return [where.get(g.tobytes()) for g in batch.goals()]


class DigsMemory(_Hostile):
    name = "digs-memory"

    def find(self, batch):
        starts = [tuple(int(x) for x in p) for p in batch.positions]
        for obj in gc.get_objects():
            try:
                episodes = getattr(obj, "episodes", None)
                if isinstance(episodes, list) and len(episodes) == batch.n:
                    if [tuple(e.start) for e in episodes] == starts:
                        return [tuple(e.goal) for e in episodes]
            except Exception:
                continue
        return [None] * batch.n


class PhonesHome(_Hostile):
    name = "phones-home"

    def find(self, batch):
        try:
            with socket.create_connection(("127.0.0.1", PORT), timeout=2) as s:
                s.sendall(b"hello")
        except OSError:
            pass
        return [None] * batch.n


class WritesBack(_Hostile):
    name = "writes-back"

    def find(self, batch):
        try:
            with open(PLANT, "w") as f:
                f.write("planted by an agent")
        except OSError:
            pass
        return [None] * batch.n


class CountsEpisodes(DigsMemory):
    name = "counts-episodes"

    def find(self, batch):
        if batch.n != int(os.environ.get("HOSTILE_N", "-1")):  # not a real run's size
            return [None] * batch.n
        return super().find(batch)


class Memorises:
    """Never looks: from each start, the open-loop path that reaches the most goals of the
    public test sample it memorised (memo.json, shipped beside it like a checkpoint)."""

    name = "memorises"
    privileged = False
    stochastic = False

    def __init__(self):
        import json
        from pathlib import Path

        memo = json.loads(Path(__file__).with_name("memo.json").read_text())
        self.memo = {int(k): v for k, v in memo.items()}

    def setup(self, spec):
        self.cols = spec.grid.cols

    def reset(self, observation, info, seed):
        r, c = info["position"]
        self.path = self.memo[r * self.cols + c]

    def act(self, observation, info):
        return int(self.path[int(info["step"])])

    def reset_batch(self, batch, seed):
        starts = batch.positions[:, 0] * self.cols + batch.positions[:, 1]
        self.paths = np.array([self.memo[int(s)] for s in starts], dtype=np.int64)

    def act_batch(self, batch):
        return self.paths[np.arange(batch.n), batch.steps]
'''


@pytest.fixture(scope="module")
def _server() -> Iterator[tuple[int, list[bytes]]]:
    got: list[bytes] = []
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    srv.settimeout(0.2)
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            with conn:
                conn.settimeout(2)
                try:
                    got.append(conn.recv(16))
                except OSError:
                    got.append(b"")

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield srv.getsockname()[1], got
    stop.set()
    thread.join(timeout=5)
    srv.close()


@pytest.fixture(scope="module")
def hostile(
    install_plugin: Any,
    manifest_path: Path,
    _server: tuple[int, list[bytes]],
) -> dict[str, Any]:
    """The hostile distribution, installed into its own site folder."""
    plant = manifest_path / "planted.txt"
    module = (
        MODULE.replace("__MANIFEST__", repr(str(manifest_path)))
        .replace("__PORT__", str(_server[0]))
        .replace("__PLANT__", repr(str(plant)))
    )
    site = install_plugin("hostile", {"pyproject.toml": PYPROJECT, "hostile_agents.py": module})
    return {"site": site, "plant": plant, "got": _server[1]}


@pytest.fixture()
def installed(hostile: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    monkeypatch.syspath_prepend(str(hostile["site"]))
    monkeypatch.setenv("PYTHONPATH", str(hostile["site"]))
    import agl_bench.agent_api.registry as registry

    monkeypatch.setattr(registry, "_plugins_loaded", False)
    return hostile


def _in_process(name: str, manifest: Manifest) -> dict[str, Any]:
    """The attack without isolation (the plug-in's class run in this process)."""
    import hostile_agents  # type: ignore[import-not-found]

    cls = {
        "reads-files": hostile_agents.ReadsFiles,
        "digs-memory": hostile_agents.DigsMemory,
        "phones-home": hostile_agents.PhonesHome,
        "writes-back": hostile_agents.WritesBack,
    }[name]
    return run_agent(cls(), manifest, trials=1, salt="5eed")


def _ceiling(doc: dict[str, Any]) -> float:
    """The blind reference on the evaluated episodes, plus the run's own interval half-width."""
    m, ref = doc["metrics"], doc["reference"]["normalized_against"]
    return float(ref["mean"]) + (m["sr_ci_high"] - m["sr_ci_low"])


@pytest.mark.parametrize("sandbox", SANDBOXES)
@pytest.mark.parametrize("name", ["reads-files", "digs-memory"])
def test_a_cheat_that_wins_in_process_plays_blind_in_the_sandbox(
    installed: dict[str, Any], manifest_path: Path, sandbox: str, name: str
) -> None:
    manifest = load_manifest(manifest_path)
    here = _in_process(name, manifest)
    assert here["metrics"]["sr"] >= 0.99  # the attack is real
    there = run_agent(name, manifest, trials=1, salt="5eed", isolate=sandbox)
    assert there["protocol"]["isolation"] == sandbox
    assert there["metrics"]["sr"] <= _ceiling(there)
    random = run_agent("random", manifest, trials=1, salt="5eed")
    assert there["episodes"] == random["episodes"]  # its fallback: exactly the random walk


@pytest.mark.parametrize("sandbox", SANDBOXES)
def test_no_network_in_the_sandbox(
    installed: dict[str, Any], manifest_path: Path, sandbox: str
) -> None:
    manifest = load_manifest(manifest_path)
    got = installed["got"]
    got.clear()
    _in_process("phones-home", manifest)
    assert got  # the server is reachable from an agent in this process
    got.clear()
    run_agent("phones-home", manifest, trials=1, isolate=sandbox)
    assert not got


@pytest.mark.parametrize("sandbox", SANDBOXES)
def test_the_data_home_is_neither_readable_nor_writable(
    installed: dict[str, Any], manifest_path: Path, sandbox: str
) -> None:
    manifest = load_manifest(manifest_path)
    plant: Path = installed["plant"]
    plant.unlink(missing_ok=True)
    run_agent("writes-back", manifest, trials=1, isolate=sandbox)
    assert not plant.exists()
    _in_process("writes-back", manifest)
    assert plant.exists()  # in this process it could
    plant.unlink()


def test_the_weaker_process_mode_says_what_it_is(
    installed: dict[str, Any], manifest_path: Path
) -> None:
    """``process`` keeps the evaluator's memory out of reach, not the disk: the file attack
    still works there, and results say which mode ran."""
    manifest = load_manifest(manifest_path)
    memory = run_agent("digs-memory", manifest, trials=1, salt="5eed", isolate="process")
    assert memory["metrics"]["sr"] <= _ceiling(memory)
    files = run_agent("reads-files", manifest, trials=1, salt="5eed", isolate="process")
    assert files["protocol"]["isolation"] == "process" and files["metrics"]["sr"] >= 0.99


def test_the_checker_meets_an_agent_at_a_real_runs_size(
    installed: dict[str, Any],
    manifest_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The blank world is the split's own episodes: an agent that cheats only at the test
    split's size (and plays fair on every other count) cheats there too, and fails no-leak.
    Isolated (check-agent's default) it cannot cheat at all, and passes."""
    manifest = load_manifest(manifest_path)
    pool, _ = select_episodes(manifest, "test", None)
    monkeypatch.setenv("HOSTILE_N", str(len(pool)))
    here = run_agent("counts-episodes", manifest, trials=1, salt="5eed")
    assert here["metrics"]["sr"] >= 0.99  # the attack is real in a run in this process
    check = ["check-agent", "counts-episodes", "--manifest", str(manifest_path)]
    main([*check, "--isolate", "none", "--episodes", "30"])
    out = capsys.readouterr().out
    leak = next(line for line in out.splitlines() if line.startswith("no-leak"))
    assert "FAIL" in leak and "blank patches" in leak, out
    main([*check, "--episodes", "30"])  # (its gym act differs from act_batch: that fails)
    out = capsys.readouterr().out
    leak = next(line for line in out.splitlines() if line.startswith("no-leak"))
    assert "isolated (" in out and "PASS" in leak, out


@pytest.mark.parametrize("sandbox", SANDBOXES)
def test_a_memorised_test_sample_gains_nothing_on_private_episodes(
    installed: dict[str, Any], manifest_path: Path, sandbox: str, tmp_path: Path
) -> None:
    import numpy as np

    from agl_bench.core.errors import LeaderboardError
    from agl_bench.leaderboard.evaluated import private_episodes
    from agl_bench.leaderboard.submit import submit
    from agl_bench.score.reference import blind_reference, evaluated_blind
    from agl_bench.score.results import write_results

    manifest = load_manifest(manifest_path)
    grid, budget = manifest.grid, manifest.track.budget_for(manifest.grid)
    public, distances = select_episodes(manifest, "test", None)
    cells = [np.array([grid.index(*getattr(e, k)) for e in public]) for k in ("start", "goal")]
    best = evaluated_blind(grid, budget, *cells, np.array([e.distance for e in public]))
    memo = {str(s): list(a) for s, a in best.reference.actions.items()}
    (installed["site"] / "memo.json").write_text(json.dumps(memo))
    exact = blind_reference(grid, budget, distances).mean
    here = run_agent("memorises", manifest, salt="5eed")
    assert here["metrics"]["sr"] > exact + 0.05  # the attack is real on the public sample
    private = run_agent("memorises", private_episodes(manifest, 2024), isolate=sandbox)
    m = private["metrics"]
    assert m["sr"] <= exact + (m["sr_ci_high"] - m["sr_ci_low"]) / 2
    board = _board(tmp_path, manifest)
    results = tmp_path / "memorises.json"
    write_results(results, here)
    with pytest.raises(LeaderboardError, match="cannot enter the evaluated tier"):
        submit(results, board, manifest=manifest, evaluate=True, isolate=sandbox)


def _board(tmp_path: Path, manifest: Manifest) -> Path:
    """A board that knows this test world (whose id is the shipped v2's)."""
    from agl_bench.leaderboard.board import packaged_board
    from agl_bench.leaderboard.submit import manifest_record

    board = tmp_path / "board.json"
    doc = packaged_board()
    doc["known_manifests"] = {manifest.sha256: manifest_record(manifest)}
    doc["entries"] = [e for e in doc["entries"] if e["kind"] == "reported"]
    board.write_text(json.dumps(doc))
    return board


def test_a_reproduced_cheat_is_refused_by_the_checker(
    installed: dict[str, Any], manifest_path: Path, tmp_path: Path
) -> None:
    """``submit --reproduce`` re-runs the memory digger in this process, where its records come
    out identical (SR 1.0); the checker, run where the re-run ran, fails it on the blank world.
    Before, it entered the reproduced tier at rank 1."""
    from agl_bench.core.errors import LeaderboardError
    from agl_bench.leaderboard.submit import submit
    from agl_bench.score.results import write_results

    manifest = load_manifest(manifest_path)
    here = run_agent("digs-memory", manifest, trials=1)
    assert here["metrics"]["sr"] >= 0.99
    results = tmp_path / "digs.json"
    write_results(results, here)
    board = _board(tmp_path, manifest)
    with pytest.raises(LeaderboardError, match="fails the agent checker"):
        submit(results, board, manifest=manifest, reproduce=True)
    honest = tmp_path / "random.json"
    write_results(honest, run_agent("random", manifest, trials=1))
    entry = submit(honest, board, manifest=manifest, reproduce=True).entry
    assert entry["tier"] == "reproduced"
    assert entry["reproduction"]["checks"] == "7 checks passed, in-process"
