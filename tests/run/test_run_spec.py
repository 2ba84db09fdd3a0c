"""The run's settings, resolved once (:class:`agl_bench.run.spec.RunSpec`): defaults from the
manifest's track, values checked, the agent's part settled once it exists, and passed down whole
(the runner, the evaluator and the results document read the same spec)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from agl_bench.agents import make_agent
from agl_bench.core.errors import AglError, ProtocolError
from agl_bench.data.manifest import Manifest
from agl_bench.run.evaluate import evaluate, run_spec
from agl_bench.run.runner import run_agent
from agl_bench.run.spec import RunSpec


def test_defaults_come_from_the_manifest_and_its_track(manifest: Manifest) -> None:
    spec = RunSpec.resolve(manifest)
    assert spec.budget == manifest.track.budget_for(manifest.grid) == 10
    assert spec.distances == manifest.distances and spec.split == "test"
    assert spec.trials is None and spec.mode == "auto" and len(spec.salt) == 32
    assert RunSpec.resolve(manifest).salt != spec.salt  # a fresh secret per run
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.budget = 3  # type: ignore[misc]


def test_the_agents_part_is_settled_by_the_agent(manifest: Manifest) -> None:
    spec = RunSpec.resolve(manifest)
    random = spec.for_agent(make_agent("random"))
    blind = spec.for_agent(make_agent("blind"))
    assert (random.trials, random.mode, random.seeds) == (5, "batched", [0, 1, 2, 3, 4])
    assert (blind.trials, blind.seeds) == (1, [0])
    assert random.batch_size == 1 << 16
    assert RunSpec.resolve(manifest, trials=2).for_agent(make_agent("random")).trials == 2
    with pytest.raises(AglError, match="not settled"):
        _ = spec.seeds


@pytest.mark.parametrize(
    ("given", "match"),
    [
        ({"budget": 0}, "budget"),
        ({"modality": "smell"}, "modality"),
        ({"trials": 0}, "trials must be >= 1"),
        ({"mode": "fast"}, "mode must be auto, batched or gym"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
        ({"salt": "not hex"}, "hex digits"),
        ({"distances": (99,)}, "99"),
    ],
)
def test_bad_settings_are_refused_by_name(manifest: Manifest, given: dict, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        RunSpec.resolve(manifest, **given)


def test_a_spec_round_trips_through_json(manifest: Manifest) -> None:
    spec = RunSpec.resolve(manifest, distances=(4, 6), seed=7).for_agent(make_agent("random"))
    assert RunSpec.from_json(json.loads(json.dumps(spec.to_json()))) == spec


def test_evaluate_is_run_spec_with_the_spec_of_its_arguments(manifest: Manifest) -> None:
    agent = make_agent("random")
    spec = RunSpec.resolve(manifest, trials=2, seed=4)
    by_spec = run_spec(agent, manifest, spec)
    by_args = evaluate(agent, manifest, trials=2, seed=4, salt=spec.salt)
    assert by_spec.records == by_args.records and by_spec.settings == by_args.settings
    assert by_spec.settings is not None and by_spec.settings.trials == 2


def test_the_results_document_states_the_spec_the_run_used(manifest: Manifest) -> None:
    doc = run_agent("random", manifest, distances=(5, 7), trials=2, seed=1)
    p = doc["protocol"]
    assert (p["budget"], p["distances"], p["trials"], p["seeds"]) == (10, [5, 7], 2, [1, 2])
    assert p["evaluator"] == "batched" and len(p["salt"]) == 32
    assert {r["distance"] for r in doc["episodes"]} == {5, 7}


def test_a_misspelt_setting_is_refused_with_the_closest(manifest: Manifest) -> None:
    """Every entry point passes its settings to RunSpec.resolve unread, so a misspelt one is
    refused there by name, not silently dropped."""
    from agl_bench.core.errors import NotFoundError

    with pytest.raises(NotFoundError, match=r"unknown run setting 'budjet'.*'budget'"):
        RunSpec.resolve(manifest, budjet=5)  # type: ignore[call-arg]
    with pytest.raises(NotFoundError, match="'budjet'"):
        run_agent("random", manifest, budjet=5)  # type: ignore[call-arg]
    with pytest.raises(NotFoundError, match="'trails'"):
        evaluate(make_agent("random"), manifest, trails=2)  # type: ignore[call-arg]


@pytest.mark.parametrize(
    ("given", "match"),
    [
        ({"trials": "five"}, "trials must be"),
        ({"seed": "x"}, "seed must be"),
        ({"trials": 2.5}, "trials must be"),
        ({"batch_size": True}, "batch_size must be"),
    ],
)
def test_a_setting_of_the_wrong_kind_is_a_message(
    manifest: Manifest, given: dict, match: str
) -> None:
    """A string or a fraction for a count ended in int()'s traceback."""
    with pytest.raises(ProtocolError, match=match):
        RunSpec.resolve(manifest, **given)
