"""Helpers of the adversarial leaderboard and results tests (a plain module, not a conftest).

Every case runs ``agl-bench`` in-process through :func:`agl_bench.app.cli.main` and ends in one
verdict, the form the hardening issue counts cases in:

* ``clean``: the right answer, or a refusal with one clear line on stderr and a non-zero exit;
* ``wrong``: accepted, or refused without a clear message, or a wrong file on disk;
* ``traceback``: an exception escaped the command;
* ``lost``: data that was there before is gone or corrupted (a board, a results file).

A test asserts ``verdict == "clean"``; a failure message starts with the verdict it got.
"""

from __future__ import annotations

import copy
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from agl_bench.app.cli import main
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.run.runner import run_agent

#: A tiny paper-track manifest (5 x 5, B = 10, four test areas); version 7 keeps its id apart from
#: the shipped synthetic-5x5-v2 and the other test manifests.
TINY: dict[str, Any] = {
    "grid": 5,
    "n_train": 1,
    "n_val": 1,
    "n_test": 4,
    "cell_px": 16,
    "version": 7,
}

Doc = dict[str, Any]


@dataclass
class World:
    """A manifest built once per test module and real results documents run on it."""

    manifest_path: Path
    runs: dict[str, Doc] = field(default_factory=dict)

    @property
    def manifest(self) -> Manifest:
        return load_manifest(self.manifest_path)

    def doc(self, name: str) -> Doc:
        """A copy of a run a test may change."""
        return copy.deepcopy(self.runs[name])

    def board(self, folder: Path) -> Path:
        """A fresh writable board in ``folder`` that knows this world's manifest."""
        from agl_bench.leaderboard.submit import register_manifest

        path = folder / "leaderboard.json"
        register_manifest(self.manifest, path)
        return path


def make_world(root: Path, budgets: tuple[int, ...] = ()) -> World:
    """Build the tiny manifest in ``root`` and run random (two trials) and the oracle on it; with
    ``budgets``, also a one-trial random run at each of those budgets (``random@B``)."""
    path, _ = SyntheticBuilder(**TINY).build(root, progress=False)
    m = load_manifest(path)
    world = World(path)
    world.runs["random"] = dict(run_agent("random", m, trials=2, seed=0))
    world.runs["oracle"] = dict(run_agent("oracle", m))
    for budget in budgets:
        world.runs[f"random@{budget}"] = dict(run_agent("random", m, trials=1, budget=budget))
    return world


def write_json(path: Path, doc: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


@dataclass
class Ran:
    """What one in-process ``agl-bench`` command did."""

    rc: int | None
    out: str
    err: str
    exc: BaseException | None


def cli(capsys: pytest.CaptureFixture[str], *args: str | Path) -> Ran:
    """Run ``agl-bench ARGS`` in-process; an exception that escapes ``main`` is kept, not raised."""
    capsys.readouterr()
    exc: BaseException | None = None
    rc: int | None
    try:
        rc = main([str(a) for a in args])
    except SystemExit as stop:  # argparse
        rc = stop.code if isinstance(stop.code, int) else 2
    except Exception as error:  # the case under test: "a traceback escaped"
        rc, exc = None, error
    captured = capsys.readouterr()
    return Ran(rc, captured.out, captured.err, exc)


def submit_cli(
    capsys: pytest.CaptureFixture[str], world: World, results: Path, board: Path, *extra: str
) -> Ran:
    """``agl-bench submit RESULTS --leaderboard BOARD --manifest <the world's>``."""
    manifest = world.manifest_path
    return cli(capsys, "submit", results, "--leaderboard", board, "--manifest", manifest, *extra)


def refused_submit(
    capsys: pytest.CaptureFixture[str],
    world: World,
    results: Path,
    board: Path,
    match: str,
    *extra: str,
) -> str:
    """The verdict of a ``submit`` that must refuse with one line matching ``match`` and leave
    ``board`` byte for byte as it was (:func:`submit_cli`, :func:`refused`, :func:`kept`)."""
    before = board.read_bytes()
    return kept(refused(submit_cli(capsys, world, results, board, *extra), match), board, before)


def run_cli(capsys: pytest.CaptureFixture[str], world: World, out: Path) -> Ran:
    """``agl-bench run --agent oracle --manifest <the world's> --out OUT --quiet --force``
    (``--force``: the tests write over files on purpose)."""
    args = (
        "--agent",
        "oracle",
        "--manifest",
        world.manifest_path,
        "--out",
        out,
        "--quiet",
        "--force",
    )
    return cli(capsys, "run", *args)


def refused(ran: Ran, match: str) -> str:
    """The verdict of a command that must refuse with one clear line matching ``match``."""
    if ran.exc is not None:
        return f"traceback: {type(ran.exc).__name__}: {str(ran.exc)[:300]}"
    if ran.rc == 0:
        return f"wrong: accepted (exit 0): {ran.out.strip()[:300]!r}"
    lines = ran.err.strip().splitlines()
    if len(lines) != 1 or not re.search(match, lines[0]):
        return f"wrong: exit {ran.rc} without the expected one-line message: {ran.err[:400]!r}"
    return "clean"


def accepted(ran: Ran) -> str:
    """The verdict of a command that must succeed."""
    if ran.exc is not None:
        return f"traceback: {type(ran.exc).__name__}: {str(ran.exc)[:300]}"
    if ran.rc != 0:
        return f"wrong: refused (exit {ran.rc}): {ran.err.strip()[:400]!r}"
    return "clean"


def kept(verdict: str, path: Path, before: bytes | None) -> str:
    """``lost`` when a command that refused changed ``path`` anyway (``before`` None: it did not
    exist and must not); an accepted case stays ``wrong`` (the board grew, nothing was lost)."""
    now = path.read_bytes() if path.exists() else None
    if now != before and not verdict.startswith("wrong: accepted"):
        return f"lost: {path.name} changed ({verdict})"
    return verdict


def leftovers(folder: Path) -> list[str]:
    """Temporary files of the atomic writes left in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))
