"""The protocol a results file states is checked against its manifest's track at submit: the budget
is the track's, and the goal modality is one the manifest has and the agent takes."""

from __future__ import annotations

from pathlib import Path

import pytest
from adv_board_helpers import (
    World,
    accepted,
    make_world,
    refused_submit,
    submit_cli,
    write_json,
)

from agl_bench.run.runner import run_agent


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    return make_world(tmp_path_factory.mktemp("adv-protocol"), budgets=(1000, 11, 9))


@pytest.mark.parametrize("budget", [1000, 11, 9])
def test_a_run_at_another_budget_is_refused(
    budget: int, world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A random walk at B = 1000 reaches almost every goal; it is a real run, but not of the
    track's protocol (B = 10 on the paper track's 5 x 5), so it cannot make its own track."""
    doc = world.doc(f"random@{budget}")
    if budget == 1000:
        assert doc["metrics"]["sr"] > 0.95  # what the entry would have claimed
    results = write_json(tmp_path / "budget.json", doc)
    board = world.board(tmp_path / "b")
    match = rf"budget\.json: protocol\.budget={budget}.*paper track v1.*B=10"
    verdict = refused_submit(capsys, world, results, board, match)
    assert verdict == "clean", verdict


def test_the_track_budget_is_accepted(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = write_json(tmp_path / "r.json", world.doc("random"))
    board = world.board(tmp_path / "b")
    ran = submit_cli(capsys, world, results, board)
    assert accepted(ran) == "clean", ran.err


def test_a_modality_the_agent_does_not_take_is_refused(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """AirLoc declares aerial goals only; a file naming it on text goals was relabelled."""
    doc = world.doc("random")
    doc["agent"]["name"] = "airloc"
    doc["protocol"]["modality"] = "text"
    results = write_json(tmp_path / "relabelled.json", doc)
    board = world.board(tmp_path / "b")
    match = r"relabelled\.json: protocol\.modality='text'.*'airloc'.*aerial"
    verdict = refused_submit(capsys, world, results, board, match)
    assert verdict == "clean", verdict


def test_a_modality_the_manifest_lacks_is_refused(
    world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = world.doc("random")
    doc["protocol"]["modality"] = "ground"
    results = write_json(tmp_path / "ground.json", doc)
    board = world.board(tmp_path / "b")
    verdict = refused_submit(
        capsys, world, results, board, r"ground\.json: protocol\.modality='ground'"
    )
    assert verdict == "clean", verdict


def test_a_goal_blind_agent_relabelled_text_is_a_true_text_run(world: World) -> None:
    """Why an aerial random walk labelled text is accepted: the random agent never looks at the
    goal, so its text run is record for record the aerial run (and `--reproduce` re-runs the
    label it states). An agent that reads the goal is caught by the check above or by the re-run."""
    salt = world.doc("random")["protocol"]["salt"]
    text = dict(run_agent("random", world.manifest, trials=2, seed=0, modality="text", salt=salt))
    assert text["episodes"] == world.doc("random")["episodes"]
