"""The settings of one evaluation run, resolved once: :class:`RunSpec`.

Every entry point (``agl-bench run``, :func:`agl_bench.evaluate`, the runner, the Ray runner,
the agent checker, :func:`agl_bench.run.evaluate.evaluate`) turns its keyword arguments into one
frozen :class:`RunSpec` with :meth:`RunSpec.resolve`, where the defaults are decided (the budget
by the manifest's track, the distance set by the manifest, the salt fresh), and passes it down
whole. :meth:`RunSpec.for_agent` settles what depends on the agent (trials, mode, batch size)
once the agent exists; the Ray driver resolves the rest before any worker starts, each worker
settles the agent's part with its own copy of the agent.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from agl_bench.agent_api.base import supports_batch
from agl_bench.core.errors import AglError, ProtocolError, unknown
from agl_bench.core.protocol import check_budget, check_modality
from agl_bench.core.specs import Episode
from agl_bench.data.manifest import Manifest

if TYPE_CHECKING:
    from typing import Unpack  # Python 3.11; annotations only (the package runs on 3.10)

__all__ = ["MODES", "RunSettings", "RunSpec", "check_salt", "new_salt", "select_episodes"]

#: How the evaluator drives the agent: ``auto`` picks ``batched`` when the agent supports it.
MODES = ("auto", "batched", "gym")
#: Episodes per chunk on the batched path when neither the caller nor the agent says.
DEFAULT_BATCH_SIZE = 1 << 16

_HEX = frozenset("0123456789abcdef")


def new_salt() -> str:
    """A fresh per-run secret: 128 random bits from the operating system, as hex."""
    return secrets.token_hex(16)


def check_salt(salt: Any) -> str:
    """``salt`` if it is a valid run salt (``""`` or up to 64 hex digits), else a ProtocolError."""
    if not isinstance(salt, str) or len(salt) > 64 or any(c not in _HEX for c in salt):
        raise ProtocolError(
            f"a run salt is a string of at most 64 hex digits (as results record it under "
            f"protocol.salt), got {salt!r}"
        )
    return salt


def select_episodes(
    manifest: Manifest, split: str, distances: Sequence[int] | None
) -> tuple[list[Episode], tuple[int, ...]]:
    """The split's fixed episodes at ``distances`` (default: the manifest's distance set), and
    that set: :meth:`Manifest.select <agl_bench.data.manifest.Manifest.select>`."""
    return manifest.select(split, distances)


class RunSettings(TypedDict, total=False):
    """The keyword arguments every entry point takes for a run and passes on, unread, to
    :meth:`RunSpec.resolve` (the one place that lists their defaults): ``evaluate(...)``,
    ``runner.run_agent(...)`` and the Ray runner take ``**settings`` of this shape."""

    split: str
    budget: int | None
    distances: Sequence[int] | None
    modality: str
    trials: int | None
    seed: int
    mode: str
    salt: str | None
    batch_size: int | None


#: Every setting's default: what a run without it does (budget, distances, trials, salt and
#: batch size are decided by the manifest's track, the manifest, the agent and a fresh secret).
DEFAULTS: RunSettings = {
    "split": "test",
    "budget": None,
    "distances": None,
    "modality": "aerial",
    "trials": None,
    "seed": 0,
    "mode": "auto",
    "salt": None,
    "batch_size": None,
}


def _whole(name: str, value: Any, low: int) -> int:
    """``value`` as an int if it is a whole number >= ``low`` (numpy's too), else a
    ProtocolError naming the setting (a string or a fraction used to end in a traceback)."""
    whole = isinstance(value, int | np.integer) and not isinstance(value, bool)
    if not whole or int(value) < low:
        raise ProtocolError(f"{name} must be >= {low} (a whole number), got {name}={value!r}")
    return int(value)


@dataclass(frozen=True)
class RunSpec:
    """Every setting of one evaluation run, with its defaults resolved.

    Attributes:
        split: The split evaluated (``test`` or ``val``).
        budget: Step budget B (the track's for the grid unless given).
        distances: The run's distance set C (the manifest's unless given; on given episodes,
            theirs).
        modality: Goal modality (``aerial``, ``ground``, ``text``).
        trials: Trials; None until :meth:`for_agent` (5 for a stochastic agent, else 1).
        seed: Seed of trial 0 (trial ``t`` uses ``seed + t``).
        mode: ``auto`` until :meth:`for_agent`, then ``batched`` or ``gym``.
        salt: The run's secret salt (fresh unless given; results publish it after the run).
        batch_size: Episodes per batched chunk; None until :meth:`for_agent` (the agent's
            ``eval_batch_size``, else 65,536). Never changes a record.
    """

    split: str
    budget: int
    distances: tuple[int, ...]
    modality: str
    trials: int | None
    seed: int
    mode: str
    salt: str
    batch_size: int | None = None

    @classmethod
    def resolve(
        cls,
        manifest: Manifest,
        *,
        episodes: Sequence[Episode] | None = None,
        **settings: Unpack[RunSettings],
    ) -> RunSpec:
        """The spec of a run on ``manifest``: every default decided here, every value checked.

        ``episodes``: the run's own episodes instead of the split's (their distances are then
        the default distance set, and ``distances`` is not checked against the manifest).
        ``settings``: :class:`RunSettings` (a key not among them is refused by name).
        """
        unknown_keys = sorted(set(settings) - set(DEFAULTS))
        if unknown_keys:
            raise unknown("run setting", unknown_keys[0], list(DEFAULTS))
        given: RunSettings = {**DEFAULTS, **settings}
        split, budget, distances = given["split"], given["budget"], given["distances"]
        modality, trials, seed = given["modality"], given["trials"], given["seed"]
        mode, salt, batch_size = given["mode"], given["salt"], given["batch_size"]
        manifest.check_split(split)
        if budget is None:
            budget = manifest.track.budget_for(manifest.grid)
        check_budget(budget)
        check_modality(modality)
        if modality not in manifest.modalities:
            raise ProtocolError(
                f"manifest {manifest.id} has no {modality!r} goals; it has "
                f"{list(manifest.modalities)}"
            )
        if episodes is None:
            wanted = manifest.run_distances(distances)
        elif distances is not None:
            wanted = tuple(int(d) for d in distances)
        else:
            wanted = tuple(sorted({e.distance for e in episodes}))
        if trials is not None:
            trials = _whole("trials", trials, 1)
        seed = _whole("seed", seed, 0)
        if mode not in MODES:
            raise ProtocolError(f"mode must be auto, batched or gym, got mode={mode!r}")
        if batch_size is not None:
            batch_size = _whole("batch_size", batch_size, 1)
        return cls(
            split=split,
            budget=int(budget),
            distances=wanted,
            modality=modality,
            trials=trials,
            seed=seed,
            mode=mode,
            salt=new_salt() if salt is None else check_salt(salt),
            batch_size=batch_size,
        )

    def for_agent(self, agent: Any) -> RunSpec:
        """This spec with what depends on ``agent`` settled: trials (5 if it is stochastic,
        else 1), mode (``batched`` when it has ``act_batch``/``reset_batch``) and batch size
        (its ``eval_batch_size``); refuses a modality the agent does not take."""
        allowed = getattr(agent, "modalities", None)
        name = getattr(agent, "name", type(agent).__name__)
        if allowed is not None and self.modality not in allowed:
            raise ProtocolError(
                f"agent {name!r} does not apply to {self.modality!r} goals (it takes "
                f"{', '.join(allowed)}): not applicable"
            )
        batched = supports_batch(agent)
        mode = self.mode if self.mode != "auto" else ("batched" if batched else "gym")
        if mode == "batched" and not batched:
            raise AglError(f"agent {name!r} has no act_batch/reset_batch; use mode='gym'")
        trials = self.trials
        if trials is None:
            trials = 5 if getattr(agent, "stochastic", False) else 1
        batch_size = self.batch_size
        if batch_size is None:
            batch_size = int(getattr(agent, "eval_batch_size", None) or DEFAULT_BATCH_SIZE)
            if batch_size < 1:
                raise ProtocolError(f"batch_size must be >= 1, got batch_size={batch_size}")
        return replace(self, trials=trials, mode=mode, batch_size=batch_size)

    @property
    def seeds(self) -> list[int]:
        """The trials' seeds ``seed, seed + 1, ...`` (after :meth:`for_agent`)."""
        if self.trials is None:
            raise AglError("the run's trials are not settled yet: call RunSpec.for_agent first")
        return [self.seed + t for t in range(self.trials)]

    def episodes(self, manifest: Manifest) -> list[Episode]:
        """The split's fixed episodes at this spec's distances."""
        return manifest.select(self.split, self.distances)[0]

    def to_json(self) -> dict[str, Any]:
        """The spec as plain JSON values (it crosses to Ray workers this way)."""
        out = asdict(self)
        out["distances"] = list(self.distances)
        return out

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> RunSpec:
        """The spec :meth:`to_json` wrote."""
        return cls(**{**doc, "distances": tuple(int(d) for d in doc["distances"])})
