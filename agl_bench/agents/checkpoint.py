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

A checkpoint is input like any other file: its config is checked before anything is built
(whole numbers within bounds for the grid, budget and every layer size, so ``hidden [1e6, 1e6]``
cannot ask for terabytes; JSON nested at most 64 deep), a file that is not safetensors
(truncated, another format), weights of other shapes, and a ``state.pt`` holding anything but
tensors are refused with a message, and a checkpoint may name only a local encoder or backbone:
loading one never reaches for the network (:func:`check_local_encoder`,
:func:`check_local_backbone`).

:class:`LearnedAgent` is the base of the PPO, AiRLoc and Decision Transformer agents: it loads a
checkpoint (the shipped one by default), checks it against the run, and feeds both evaluator
paths through one batched ``_act`` method.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from agl_bench.agent_api.base import Agent, EpisodeRandom, TaskSpec
from agl_bench.core.errors import CheckpointError
from agl_bench.core.limits import MAX_JSON_DEPTH, json_depth
from agl_bench.data.io import atomic_write_bytes, atomic_write_json
from agl_bench.run.agent_record import IN_MEMORY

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
            config = cls(**kwargs)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{where} is malformed ({exc}); retrain it") from None
        problem = _config_problem(doc)
        if problem:
            raise CheckpointError(f"{where}: {problem}; retrain it with `agl-bench train`")
        return config


#: Largest width of one layer (hidden units, embedding size, positions) a checkpoint may ask for.
MAX_WIDTH = 4096
#: Most layers or attention heads, and most entries in a list of layer widths.
MAX_LAYERS = 64
#: Keys of ``config.model`` (at any depth) holding layer widths, and holding counts.
WIDTH_KEYS = frozenset({"hidden", "embed", "n_embd", "n_positions", "n_inner", "position_dim"})
COUNT_KEYS = frozenset({"layers", "n_layer", "heads", "n_head"})


def _whole(value: Any, low: int, high: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def _config_problem(doc: dict[str, Any]) -> str | None:
    """Why a checkpoint config would build something it should not (wrong types, sizes past
    the bounds), or None."""
    from agl_bench.core.limits import MAX_BUDGET, MAX_GRID

    grid = doc.get("grid")
    if not (
        isinstance(grid, list) and len(grid) == 2 and all(_whole(v, 2, MAX_GRID) for v in grid)
    ):
        return f"grid {str(grid)[:40]} must be two whole numbers 2..{MAX_GRID}"
    if not _whole(doc.get("budget"), 1, MAX_BUDGET):
        return f"budget {str(doc.get('budget'))[:40]} must be a whole number 1..{MAX_BUDGET}"
    if not _whole(doc.get("embed_dim"), 1, MAX_WIDTH):
        return f"embed_dim {str(doc.get('embed_dim'))[:40]} must be a whole number 1..{MAX_WIDTH}"
    for key in ("agent", "encoder", "encoder_id", "manifest_id", "manifest_sha256"):
        if not isinstance(doc.get(key), str):
            return f"{key} must be a string, got {str(doc.get(key))[:40]}"
    model = doc.get("model", {})
    if not isinstance(model, dict):
        return "model must be a JSON object"
    stack: list[tuple[str, Any]] = [("model", model)]
    while stack:
        path, value = stack.pop()
        items: Any = value.items() if isinstance(value, dict) else enumerate(value)
        for key, item in items:
            where = f"{path}.{key}"
            if key in WIDTH_KEYS or key in COUNT_KEYS:
                high = MAX_WIDTH if key in WIDTH_KEYS else MAX_LAYERS
                values = item if isinstance(item, list) else [item]
                if len(values) > MAX_LAYERS or not all(_whole(v, 1, high) for v in values):
                    return (
                        f"{where} = {str(item)[:40]} must be whole numbers 1..{high} (at most "
                        f"{MAX_LAYERS} of them)"
                    )
            elif isinstance(item, dict | list):
                stack.append((where, item))
    return None


def check_local_encoder(config: CheckpointConfig, where: str) -> None:
    """Refuse a checkpoint whose encoder would be fetched: it must be ``default`` (with its
    shipped weights, or a weights file that exists here: ``default:FILE``), an encoder
    file that exists here, or an open_clip model read from local files (``MODEL@FILE`` or
    ``local-dir:FOLDER``; a ``satellite`` tower that exists here).

    Raises:
        CheckpointError: Naming the encoder and what to do.
    """
    from agl_bench.encoders.base import parse_spec

    spec = config.encoder
    name, arg, options = parse_spec(spec)
    weights = arg or options.get("weights")
    local = name == "default" and (not weights or Path(weights).expanduser().is_file())
    if spec.endswith(".json"):
        local = Path(spec).expanduser().is_file()
    elif name == "openclip":
        model, _, pretrained = arg.partition("@")
        local = (model.startswith("local-dir:") and Path(model[10:]).expanduser().is_dir()) or (
            bool(pretrained) and Path(pretrained).expanduser().is_file()
        )
        satellite = options.get("satellite")
        local = local and not (satellite and not Path(satellite).expanduser().exists())
    if not local:
        raise CheckpointError(
            f"checkpoint {where} names the encoder {spec!r}, which is not a local encoder (a "
            f"pretrained tag, or a path that does not exist here); a checkpoint never makes "
            f"`run` download: fetch the weights yourself and retrain with --encoder "
            f"'openclip:MODEL@/path/to/weights' or 'openclip:local-dir:FOLDER'"
        )


def check_local_backbone(config: CheckpointConfig, where: str) -> None:
    """Refuse a checkpoint whose ``model`` names a ``pretrained`` backbone that is neither a
    local folder or file nor already in the local Hugging Face cache (loading never downloads:
    the checkpoint's weights hold everything, only the configuration is read).

    Raises:
        CheckpointError: Naming the source and what to do.
    """
    stack: list[Any] = [config.model]
    while stack:
        value = stack.pop()
        items: Any = value.items() if isinstance(value, dict) else enumerate(value)
        for key, item in items:
            if key == "pretrained" and item is not None:
                if not _local_pretrained(item):
                    raise CheckpointError(
                        f"checkpoint {where} names the pretrained backbone {str(item)[:60]!r}, "
                        f"which is neither a local folder nor in the local Hugging Face cache; "
                        f"loading a checkpoint never downloads: set it to null in "
                        f"config.json or fetch that model once yourself"
                    )
            elif isinstance(item, dict | list):
                stack.append(item)


def _local_pretrained(source: Any) -> bool:
    if not isinstance(source, str) or not source:
        return False
    if Path(source).expanduser().exists():
        return True
    if not re.fullmatch(r"[\w.-]+(/[\w.-]+)?", source):
        return False
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:  # pragma: no cover - transformers needs it
        return False
    return isinstance(try_to_load_from_cache(source, "config.json"), str)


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
    except (OSError, ValueError) as exc:  # ValueError: also bad JSON, not UTF-8
        raise CheckpointError(f"cannot read {path}: {exc}") from None
    except RecursionError:
        doc = None
    if doc is None or json_depth(doc) > MAX_JSON_DEPTH:
        raise CheckpointError(
            f"{path} must hold one JSON object nested at most {MAX_JSON_DEPTH} deep; retrain it"
        )
    return CheckpointConfig.from_json(doc, path)


def save_weights(folder: Path, state: dict[str, Any], config: CheckpointConfig) -> None:
    """Write ``model.safetensors`` (atomically) and ``config.json``."""
    from safetensors.torch import save

    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    data = save(tensors, metadata={"format": CHECKPOINT_FORMAT, "agent": config.agent})
    # Through agl-bench's own atomic write: the file gets the mode the umask gives (0644 under
    # umask 022), where safetensors' save_file created it 0600.
    atomic_write_bytes(folder / "model.safetensors", data)
    atomic_write_json(folder / "config.json", config.to_json())


def load_weights(folder: str | Path) -> tuple[CheckpointConfig, dict[str, Any]]:
    """``(config, state_dict)`` of a checkpoint folder."""
    from safetensors.torch import load_file

    config = read_config(folder)
    check_local_backbone(config, str(folder))
    path = Path(folder).expanduser() / "model.safetensors"
    if not path.is_file():
        raise CheckpointError(f"{path} is missing; the checkpoint is incomplete, retrain it")
    try:
        return config, load_file(str(path))
    except Exception as exc:  # SafetensorError (truncated, not safetensors), OSError
        raise CheckpointError(
            f"{path} is not a readable safetensors file ({str(exc)[:120]}): truncated, or "
            f"another format under that name; copy it again or retrain it"
        ) from None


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
    try:
        state = torch.load(last / "state.pt", map_location="cpu", weights_only=True)
    except Exception as exc:  # UnpicklingError (not tensors only), truncated, another format
        raise CheckpointError(
            f"{last / 'state.pt'} was refused ({type(exc).__name__}: "
            f"{(str(exc).splitlines() or [''])[0][:100]}): it holds more than tensors, or is "
            f"truncated; nothing in it was run. Delete "
            f"{last} to train from the start, or resume from a copy you trust"
        ) from None
    try:
        progress = json.loads((last / "progress.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        raise CheckpointError(
            f"cannot read {last / 'progress.json'} ({str(exc)[:80]}); delete {last} to train "
            f"from the start"
        ) from None
    if not isinstance(state, dict) or not isinstance(progress, dict):
        raise CheckpointError(f"{last} does not hold a resumable state; delete it to start over")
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
    #: Shipped checkpoint folder name (default: the agent's name).
    shipped: ClassVar[str | None] = None
    #: The agent a usable checkpoint was trained as (default: the agent's name); ablations that
    #: run another agent's checkpoint set it.
    checkpoint_agent: ClassVar[str | None] = None

    #: The agent loads weights: results record ``checkpoint_sha256`` (None for an in-memory
    #: model) and ``reproduce`` checks it. False for a variant that uses no model.
    loads_checkpoint: bool = True
    #: The folder the weights came from; None for an in-memory model.
    checkpoint_folder: Path | None = None

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        model: Any = None,
        config: CheckpointConfig | None = None,
        encoder: Any = None,
    ) -> None:
        self._start_state(encoder, default_checkpoint=checkpoint is None and model is None)
        if model is not None:
            if config is None:
                raise CheckpointError("an in-memory model needs its CheckpointConfig")
            self.adopt(model, config)
        else:
            folder = shipped_checkpoint(self.shipped or self.name)
            self.load(Path(checkpoint) if checkpoint is not None else folder)

    def _start_state(self, encoder: Any, default_checkpoint: bool) -> None:
        """The state every learned agent starts with, weights or not (a model-less ablation
        calls this alone)."""
        #: No checkpoint given: the shipped one of the run's track is used (see ``setup``).
        self.default_checkpoint = default_checkpoint
        self.loaded_track = "paper"
        self._encoder = encoder
        self.featuriser: Any = None

    @property
    def where(self) -> str:
        """Where the weights came from, for messages: the folder, or ``(in memory)``."""
        return IN_MEMORY if self.checkpoint_folder is None else str(self.checkpoint_folder)

    def adopt(self, model: Any, config: CheckpointConfig) -> None:
        """Use an in-memory network (while training) with its checkpoint config."""
        self.checkpoint_folder, self.ckpt_config, self.model = None, config, model
        self.check_config(self.where)
        self.model.eval()
        self.loaded()

    def load(self, folder: Path) -> None:
        """Load the checkpoint in ``folder`` (weights and config), checking it is this agent's."""
        self.checkpoint_folder = Path(folder)
        self.ckpt_config, state = load_weights(folder)
        self.check_config(str(folder))
        expected = self.checkpoint_agent or self.name
        retrain = f"retrain it with `agl-bench train --agent {expected}`"
        try:
            self.model = self.build(self.ckpt_config)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise CheckpointError(
                f"{folder}/config.json does not describe a {expected} network "
                f"({type(exc).__name__}: {exc}); {retrain}"
            ) from None
        try:
            missing, unexpected = self.model.load_state_dict(state, strict=False)
        except RuntimeError as exc:  # tensors of other shapes
            first = str(exc).strip().splitlines()[-1].strip()[:160]
            raise CheckpointError(
                f"{folder}/model.safetensors does not fit the {self.name} network its config "
                f"describes ({first}): {self.mismatch_reason()}; {retrain}"
            ) from None
        if missing or unexpected:
            raise CheckpointError(
                f"{folder} does not fit the {expected} network (missing {list(missing)[:3]}, "
                f"unexpected {list(unexpected)[:3]}); {retrain}"
            )
        self.model.eval()
        self.loaded()

    # -- hooks of a subclass -----------------------------------------------------------------------
    def check_config(self, where: str) -> None:
        """Refuse a checkpoint config (``self.ckpt_config``) this agent cannot run."""
        expected = self.checkpoint_agent or self.name
        if self.ckpt_config.agent != expected:
            raise CheckpointError(
                f"checkpoint {where} is for agent {self.ckpt_config.agent!r}, not a {expected} "
                f"agent; run it with --agent {self.ckpt_config.agent}"
            )

    def mismatch_reason(self) -> str:
        """Why the weights may not fit the network the config describes (for the message)."""
        return "model.safetensors and config.json come from different checkpoints"

    def loaded(self) -> None:
        """Called once the network and its config are in place (loaded or adopted)."""

    def checkpoint_label(self) -> str:
        """The checkpoint for results: ``search/gomaa`` for a shipped one, else its folder name."""
        if self.checkpoint_folder is None:
            return IN_MEMORY
        path = self.checkpoint_folder.resolve()
        try:
            return path.relative_to(SHIPPED).as_posix()
        except ValueError:
            return path.name

    def follow_track(self, spec: TaskSpec) -> None:
        """With no checkpoint given, switch to the one shipped for the run's track."""
        track = getattr(spec, "track", "paper")
        if self.default_checkpoint and track != self.loaded_track:
            folder_name = str(self.shipped or self.name)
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

            check_local_encoder(self.ckpt_config, self.where)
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


def sample_masked(
    logits: np.ndarray, mask: np.ndarray, rng: Any, rows: np.ndarray | None = None
) -> np.ndarray:
    """Actions from masked logits: sampled with ``rng`` (an
    :class:`~agl_bench.agent_api.base.EpisodeRandom`, one uniform per episode, or a numpy
    ``Generator``), or the argmax when ``rng`` is None.

    ``rows``: the logits are those of these episodes of ``rng`` only (the others have ended);
    every stream still advances, so each episode draws the same numbers either way."""
    z = np.where(mask, logits.astype(np.float64), -np.inf)
    if rng is None:
        return z.argmax(axis=1)
    z = z - z.max(axis=1, keepdims=True)
    p = np.exp(z)
    p /= p.sum(axis=1, keepdims=True)
    if isinstance(rng, EpisodeRandom):
        u = rng.random(1) if rows is None else rng.random(1)[rows]
    else:
        u = rng.random((len(p), 1))
    choice = (p.cumsum(axis=1) < u).sum(axis=1)
    # Guard against rounding: never pick a masked action.
    choice = np.minimum(choice, 3)
    bad = ~mask[np.arange(len(choice)), choice]
    if bad.any():
        choice[bad] = z[bad].argmax(axis=1)
    return choice
