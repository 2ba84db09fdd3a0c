"""Checkpoints of the learned agents: safetensors weights plus a JSON config, and their checks.

A checkpoint is a folder::

    DIR/
        config.json          # agent, encoder identity, manifest hash, grid, budget, model and
                             # training settings, the val scores that selected the weights
        model.safetensors    # the weights selected on val (what `agl-bench run` loads)
        last/
            state.pt         # weights + optimiser of the last step (torch.load(weights_only=True))
            progress.json    # step reached, best val score so far, history (for --resume)

Only tensors are ever read back: ``model.safetensors`` through safetensors, ``state.pt`` through
``torch.load(weights_only=True)``; nothing is unpickled. A checkpoint made with another encoder
(``encoder_id``) or for another grid is refused with a message that says which and what to do.

:class:`LearnedAgent` is the base of the PPO, AiRLoc and Decision Transformer agents: it loads a
checkpoint (the shipped one by default), checks it against the run, and feeds both evaluator
paths through one batched ``_act`` method.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from agl_bench.agents.base import Agent, EpisodeRandom, TaskSpec
from agl_bench.errors import CheckpointError
from agl_bench.io import atomic_write_json

CHECKPOINT_FORMAT = "agl-bench-agent-checkpoint"
CHECKPOINT_SCHEMA_VERSION = 1
SHIPPED = Path(__file__).resolve().parent / "checkpoints"


@dataclass(frozen=True)
class CheckpointConfig:
    """What a checkpoint is; stored as ``config.json``.

    Attributes:
        agent: Registry name of the agent (``ppo``, ``airloc``, ``dit``).
        encoder: Encoder spec the agent was trained on (e.g. ``default``).
        encoder_id: That encoder's :attr:`~agl_bench.encoders.base.Encoder.encoder_id`.
        embed_dim: Length of the encoder's vectors.
        manifest_id: Manifest trained on.
        manifest_sha256: Its content hash.
        grid: ``[rows, cols]``.
        budget: Step budget B of training.
        model: Architecture settings the agent needs to rebuild its network.
        train: Training settings and outcome (steps, seed, seconds, val scores).
    """

    agent: str
    encoder: str
    encoder_id: str
    embed_dim: int
    manifest_id: str
    manifest_sha256: str
    grid: tuple[int, int]
    budget: int
    model: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)
    format: str = CHECKPOINT_FORMAT
    schema_version: int = CHECKPOINT_SCHEMA_VERSION

    def to_json(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["grid"] = list(self.grid)
        return doc

    @classmethod
    def from_json(cls, doc: dict[str, Any], where: Path) -> CheckpointConfig:
        if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(
                f"{where} is not an agl-bench agent checkpoint (format="
                f"{doc.get('format') if isinstance(doc, dict) else None!r}); train one with "
                f"`agl-bench train --agent ppo --out DIR`"
            )
        if doc.get("schema_version") != CHECKPOINT_SCHEMA_VERSION:
            raise CheckpointError(
                f"{where} has schema_version={doc.get('schema_version')!r}; this agl-bench reads "
                f"{CHECKPOINT_SCHEMA_VERSION}; retrain it with `agl-bench train`"
            )
        known = set(cls.__dataclass_fields__)
        try:
            kwargs = {k: v for k, v in doc.items() if k in known}
            kwargs["grid"] = tuple(int(v) for v in doc["grid"])
            return cls(**kwargs)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{where} is malformed ({exc}); retrain it") from None


def shipped_checkpoint(agent: str, track: str = "paper") -> Path:
    """The checkpoint shipped for ``agent`` on ``track``: ``checkpoints/<agent>`` for the paper
    track, ``checkpoints/<track>/<agent>`` for the others."""
    return SHIPPED / agent if track == "paper" else SHIPPED / track / agent


def shipped_for_track(agent: str, folder_name: str, track: str) -> Path:
    """The shipped checkpoint of ``folder_name`` for ``track``, or a clear error."""
    folder = shipped_checkpoint(folder_name, track)
    if not (folder / "config.json").is_file():
        raise CheckpointError(
            f"agl-bench ships no {agent!r} checkpoint for the {track} track ({folder} is "
            f"missing); train one with `agl-bench train --agent {agent} --manifest M` on a "
            f"{track}-track manifest and pass it with --checkpoint DIR"
        )
    return folder


def read_config(folder: str | Path) -> CheckpointConfig:
    path = Path(folder).expanduser() / "config.json"
    if not path.is_file():
        raise CheckpointError(
            f"no checkpoint at {Path(folder)} (missing config.json); pass the folder that "
            f"`agl-bench train --out DIR` wrote"
        )
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"cannot read {path}: {exc}") from None
    return CheckpointConfig.from_json(doc, path)


def save_weights(folder: Path, state: dict[str, Any], config: CheckpointConfig) -> None:
    """Write ``model.safetensors`` (atomically) and ``config.json``."""
    from safetensors.torch import save_file

    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    tmp = folder / ".model.safetensors.tmp"
    save_file(tensors, str(tmp), metadata={"format": CHECKPOINT_FORMAT, "agent": config.agent})
    tmp.replace(folder / "model.safetensors")
    atomic_write_json(folder / "config.json", config.to_json())


def load_weights(folder: str | Path) -> tuple[CheckpointConfig, dict[str, Any]]:
    """``(config, state_dict)`` of a checkpoint folder."""
    from safetensors.torch import load_file

    config = read_config(folder)
    path = Path(folder).expanduser() / "model.safetensors"
    if not path.is_file():
        raise CheckpointError(f"{path} is missing; the checkpoint is incomplete, retrain it")
    return config, load_file(str(path))


def save_last(folder: Path, state: dict[str, Any], progress: dict[str, Any]) -> None:
    """The resumable state: tensors (and plain containers of them) plus a progress JSON."""
    import torch

    last = folder / "last"
    last.mkdir(parents=True, exist_ok=True)
    tmp = last / ".state.pt.tmp"
    torch.save(state, tmp)
    tmp.replace(last / "state.pt")
    atomic_write_json(last / "progress.json", progress)


def load_last(folder: Path) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """``(state, progress)`` saved by :func:`save_last`, or None when there is none."""
    import torch

    last = folder / "last"
    if not (last / "state.pt").is_file() or not (last / "progress.json").is_file():
        return None
    state = torch.load(last / "state.pt", map_location="cpu", weights_only=True)
    progress = json.loads((last / "progress.json").read_text(encoding="utf-8"))
    return state, progress


def check_encoder(config: CheckpointConfig, encoder: Any, where: str) -> None:
    if encoder.encoder_id != config.encoder_id:
        raise CheckpointError(
            f"checkpoint {where} was trained with encoder {config.encoder!r} "
            f"(encoder_id {config.encoder_id[:12]}), but the encoder given has encoder_id "
            f"{encoder.encoder_id[:12]}; use the encoder it was trained with or retrain it with "
            f"`agl-bench train --agent {config.agent} --encoder SPEC`"
        )


def check_task(config: CheckpointConfig, spec: TaskSpec, where: str) -> None:
    rows, cols = config.grid
    if (spec.grid.rows, spec.grid.cols) != (rows, cols):
        raise CheckpointError(
            f"checkpoint {where} was trained on a {rows}x{cols} grid, but this run uses "
            f"{spec.grid.label()}; evaluate it on a {rows}x{cols} manifest or train one with "
            f"`agl-bench train --agent {config.agent} --manifest M` on a {spec.grid.label()} "
            f"manifest"
        )


class LearnedAgent(Agent):
    """Base of the learned baselines: checkpoint loading, checks, featurisation, both paths.

    Subclasses set ``name``, implement :meth:`build` (network from ``config`` and weights),
    :meth:`begin` (per-batch state for ``n`` episodes) and :meth:`decide` (actions for features).

    Args:
        checkpoint: A checkpoint folder (default: the one shipped for the default encoder).
        model: An in-memory network (used while training; then ``config`` is required).
        config: The checkpoint config that goes with ``model``.
    """

    stochastic: ClassVar[bool] = True

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        model: Any = None,
        config: CheckpointConfig | None = None,
        encoder: Any = None,
    ) -> None:
        #: No checkpoint given: the shipped one of the run's track is used (see ``setup``).
        self.default_checkpoint = checkpoint is None and model is None
        self.loaded_track = "paper"
        if model is not None:
            if config is None:
                raise CheckpointError("an in-memory model needs its CheckpointConfig")
            self.where = "(in memory)"
            self.ckpt_config = config
            self.model = model
            self.model.eval()
        else:
            self.load(Path(checkpoint) if checkpoint is not None else shipped_checkpoint(self.name))
        self._encoder = encoder
        self.featuriser: Any = None

    def load(self, folder: Path) -> None:
        """Load the checkpoint in ``folder`` (weights and config), checking it is this agent's."""
        self.where = str(folder)
        self.ckpt_config, state = load_weights(folder)
        if self.ckpt_config.agent != self.name:
            raise CheckpointError(
                f"checkpoint {folder} is for agent {self.ckpt_config.agent!r}, not "
                f"{self.name!r}; run it with --agent {self.ckpt_config.agent}"
            )
        self.model = self.build(self.ckpt_config)
        missing, unexpected = self.model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise CheckpointError(
                f"{folder} does not fit the {self.name} network (missing {list(missing)[:3]}, "
                f"unexpected {list(unexpected)[:3]}); retrain it with `agl-bench train`"
            )
        self.model.eval()

    def checkpoint_label(self) -> str:
        """The checkpoint for results: ``search/gomaa`` for a shipped one, else its folder name."""
        if self.where == "(in memory)":
            return self.where
        path = Path(self.where).resolve()
        try:
            return path.relative_to(SHIPPED).as_posix()
        except ValueError:
            return path.name

    def follow_track(self, spec: TaskSpec) -> None:
        """With no checkpoint given, switch to the one shipped for the run's track."""
        track = getattr(spec, "track", "paper")
        if self.default_checkpoint and track != self.loaded_track:
            folder_name = str(getattr(self, "shipped", self.name))
            self.load(shipped_for_track(self.name, folder_name, track))
            self.loaded_track = track
            self.featuriser = None

    # -- to implement ------------------------------------------------------------------------------
    @classmethod
    def build(cls, config: CheckpointConfig) -> Any:
        raise NotImplementedError

    def begin(self, n: int) -> None:
        """Start ``n`` episodes (clear memories)."""

    def decide(self, features: np.ndarray, mask: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """``(n,)`` actions for ``(n, feature_dim)`` features and ``(n, 4)`` masks."""
        raise NotImplementedError

    # -- agent API ---------------------------------------------------------------------------------
    def encoder(self) -> Any:
        if self._encoder is None:
            from agl_bench.encoders.base import make_encoder

            self._encoder = make_encoder(self.ckpt_config.encoder, device="cpu")
        check_encoder(self.ckpt_config, self._encoder, self.where)
        return self._encoder

    def setup(self, spec: TaskSpec) -> None:
        from agl_bench.agents._features import Featuriser

        self.follow_track(spec)
        check_task(self.ckpt_config, spec, self.where)
        self.spec = spec
        if self.featuriser is None or self.featuriser.modality != spec.modality:
            self.featuriser = Featuriser(
                self.encoder(), spec.grid, self.ckpt_config.budget, spec.modality
            )

    def config(self) -> dict[str, Any]:
        c = self.ckpt_config
        return {
            "checkpoint": self.checkpoint_label(),
            "encoder": c.encoder,
            "encoder_id": c.encoder_id,
            "trained_on": c.manifest_id,
            "trained_manifest_sha256": c.manifest_sha256,
            "train_steps": c.train.get("steps"),
            "selected_step": c.train.get("selected_step"),
            "model": c.model,
        }

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        self.rng = EpisodeRandom([seed])
        self.begin(1)

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        feats = self.featuriser.single(observation)
        mask = np.asarray(info["action_mask"], dtype=bool).reshape(1, 4)
        steps = np.array([int(observation["step"])])
        return int(self.decide(feats, mask, steps)[0])

    def reset_batch(self, batch: Any, seed: int) -> None:
        self.rng = batch.rng
        self._goals = self.featuriser.batch_goals(batch)
        self.begin(batch.n)

    def act_batch(self, batch: Any) -> np.ndarray:
        feats = self.featuriser.batch(batch, self._goals)
        return self.decide(feats, batch.action_mask, batch.steps)


def sample_masked(logits: np.ndarray, mask: np.ndarray, rng: Any) -> np.ndarray:
    """Actions from masked logits: sampled with ``rng`` (an
    :class:`~agl_bench.agents.base.EpisodeRandom`, one uniform per episode, or a numpy
    ``Generator``), or the argmax when ``rng`` is None."""
    z = np.where(mask, logits.astype(np.float64), -np.inf)
    if rng is None:
        return z.argmax(axis=1)
    z = z - z.max(axis=1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    u = rng.random(1) if isinstance(rng, EpisodeRandom) else rng.random((len(p), 1))
    choice = (p.cumsum(axis=1) < u).sum(axis=1)
    # Guard against rounding: never pick a masked action.
    choice = np.minimum(choice, 3)
    bad = ~mask[np.arange(len(choice)), choice]
    if bad.any():
        choice[bad] = z[bad].argmax(axis=1)
    return choice
