"""``SB3Agent``: any stable-baselines3 / sb3-contrib policy as an agl-bench agent.

Train on ``agl_bench/AGL-v0`` (pixels) or on its
:class:`~agl_bench.run.wrappers.EmbeddingObservation` wrapper (cached encoder vectors), then hand
the
model, its policy or the saved ``.zip`` to :class:`SB3Agent`; the batched evaluator and the gym
loop then feed the policy exactly the observation it was trained on:

* **pixels** (the policy's ``patch`` space is an image): ``patch`` and ``goal`` are the patches
  the env returns (``batch.patches()`` / ``batch.goals()`` in the batched evaluator);
* **embeddings** (the policy's ``patch`` space is a vector): the cached vectors of the encoder
  the wrapper used (``batch.patch_vectors(cache)`` / ``batch.goal_vectors(cache)``, the very
  numbers ``EmbeddingObservation`` returns; the gym loop encodes the observed pixels or text and
  rounds them as the cache stores them).

``position`` and ``step`` are passed as the env gives them; a policy trained on a subset of the
keys gets that subset. The agent sees its observation and the action mask, nothing else.

Actions: the policy's action distribution (actor-critic policies: PPO, A2C, MaskablePPO) with
invalid actions masked out, sampled with the episode's own random stream (``batch.rng``), so the
results never depend on batch size or order; ``deterministic=True`` takes the most probable valid
action. Q-value policies (DQN, QR-DQN) take the best valid action.

Example::

    from sb3_contrib import MaskablePPO
    import agl_bench
    from agl_bench.agents.sb3 import SB3Agent

    model = MaskablePPO.load("my_model.zip")
    results = agl_bench.evaluate(SB3Agent(model), manifest="synthetic-5x5-v3")

From the command line (the registered agent ``sb3``)::

    agl-bench run --agent sb3 --agent-args '{"path": "my_model.zip"}'
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.agent_api.base import EpisodeRandom, TaskSpec
from agl_bench.agents.checkpoint import sample_masked
from agl_bench.core.errors import AglError

KEYS = ("patch", "goal", "position", "step")


def model_file(path: str | os.PathLike[str]) -> Path:
    """The zip ``model.save(path)`` wrote (it adds ``.zip`` when the name has no suffix)."""
    file = Path(path).expanduser()
    if not file.is_file() and file.with_suffix(".zip").is_file():
        file = file.with_suffix(".zip")
    if not file.is_file():
        raise AglError(
            f"no stable-baselines3 model at {path}; pass the file that `model.save(PATH)` wrote"
        )
    return file


#: Largest ``data`` (JSON) and ``policy.pth`` entries of a model zip read.
MAX_DATA_BYTES = 16 << 20
MAX_WEIGHTS_BYTES = 1 << 30
#: The entries of a model zip's ``data`` that building the policy needs.
NEEDED_DATA = ("policy_class", "observation_space", "action_space", "policy_kwargs")


def _allowed_global(module: str, name: str) -> Any:
    """The object a model zip's pickled entry may name, or None: stable-baselines3 /
    sb3-contrib policy and feature-extractor classes, gymnasium spaces, torch activation and
    optimiser classes, numpy's array, dtype and random-state constructors. Nothing that runs a
    command, opens a file or imports an arbitrary module is on the list."""
    import importlib

    import gymnasium
    import torch
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    numpy_data = {
        ("numpy", "dtype"),
        ("numpy", "ndarray"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.numeric", "_frombuffer"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy.random._pickle", "__generator_ctor"),
        ("numpy.random._pickle", "__bit_generator_ctor"),
        ("numpy.random._pickle", "__randomstate_ctor"),
        ("numpy.random._pcg64", "PCG64"),
        ("numpy.random._mt19937", "MT19937"),
        ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
        ("numpy.random.bit_generator", "SeedSequence"),
        ("collections", "OrderedDict"),
    }
    if (module, name) in numpy_data:
        return getattr(importlib.import_module(module), name)
    roots = ("stable_baselines3.", "sb3_contrib.", "gymnasium.spaces.", "torch.nn.", "torch.optim.")
    if not module.startswith(roots) or name.startswith("_"):
        return None
    obj = getattr(importlib.import_module(module), name, None)
    if not isinstance(obj, type):
        return None
    bases = (
        BasePolicy,
        BaseFeaturesExtractor,
        gymnasium.spaces.Space,
        torch.nn.Module,
        torch.optim.Optimizer,
    )
    return obj if issubclass(obj, bases) else None


def _restricted_loads(raw: bytes, what: str) -> Any:
    """Unpickle ``raw`` with :func:`_allowed_global` as the only way to reach code; anything else
    it names is refused before it is imported or called."""
    import io
    import pickle

    class Restricted(pickle.Unpickler):
        def find_class(self, module: str, name: str) -> Any:
            obj = _allowed_global(module, name)
            if obj is None:
                raise pickle.UnpicklingError(
                    f"{what} names {module}.{name}, which a policy does not need"
                )
            return obj

    return Restricted(io.BytesIO(raw)).load()


def _data_entry(value: Any, key: str, file: Path) -> Any:
    """One entry of a model zip's ``data``: plain JSON, or SB3's ``{":serialized:": base64
    pickle}`` read by :func:`_restricted_loads`."""
    import base64
    import binascii
    import pickle

    if not (isinstance(value, dict) and ":serialized:" in value):
        return value
    try:
        raw = base64.b64decode(str(value[":serialized:"]), validate=True)
        return _restricted_loads(raw, f"its data entry {key!r}")
    except (binascii.Error, pickle.UnpicklingError, EOFError, ValueError, TypeError) as exc:
        raise AglError(
            f"{file} is refused: {str(exc)[:200]}; nothing in it was run. A model zip needs "
            f"only a policy class, the spaces and plain policy settings (a model saved with "
            f"model.save from stable-baselines3 or sb3-contrib)"
        ) from None


def _zip_member(archive: Any, name: str, limit: int, file: Path) -> bytes:
    try:
        info = archive.getinfo(name)
    except KeyError:
        raise AglError(
            f"{file} holds no {name!r} entry: it is not a model saved with model.save"
        ) from None
    if info.file_size > limit:
        raise AglError(
            f"{file}: its {name!r} entry unpacks to {info.file_size} bytes, more than the "
            f"{limit} a policy may take; refused"
        )
    data: bytes = archive.read(name)
    if len(data) > limit:  # a header that lies about the size
        raise AglError(f"{file}: its {name!r} entry is larger than it says; refused")
    return data


def load_policy(path: str | os.PathLike[str]) -> Any:
    """The policy of a model saved with ``model.save(path)`` (any stable-baselines3 or
    sb3-contrib algorithm; the algorithm itself is not needed to act), on the CPU.

    Nothing in the zip can run code: stable-baselines3's own loader unpickles the zip's ``data``
    entries, so it is not used. The policy's weights are read with ``torch.load(weights_only=True)``
    (tensors only), and of ``data`` only the entries a policy needs are decoded, with an
    unpickler that can reach nothing but policy, space, layer and numpy array classes
    (:func:`_allowed_global`); a zip that names anything else is refused with the name.
    """
    import io
    import json
    import zipfile

    import torch

    file = model_file(path)
    try:
        with zipfile.ZipFile(file) as archive:
            text = _zip_member(archive, "data", MAX_DATA_BYTES, file)
            weights = _zip_member(archive, "policy.pth", MAX_WEIGHTS_BYTES, file)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise AglError(f"{file} is not a stable-baselines3 model zip ({exc})") from None
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise AglError(f"{file}: its data entry is not JSON ({str(exc)[:120]})") from None
    if not isinstance(data, dict) or "policy_class" not in data:
        raise AglError(f"{file} holds no policy (saved with model.save? it lacks policy_class)")
    entries = {k: _data_entry(data.get(k), k, file) for k in NEEDED_DATA}
    from stable_baselines3.common.policies import BasePolicy

    policy_class = entries["policy_class"]
    if not (isinstance(policy_class, type) and issubclass(policy_class, BasePolicy)):
        raise AglError(f"{file}: its policy_class is not a stable-baselines3 policy class")
    kwargs = entries["policy_kwargs"] or {}
    if not isinstance(kwargs, dict):
        raise AglError(f"{file}: its policy_kwargs is not a mapping")
    try:
        state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    except Exception as exc:  # weights_only refuses anything but tensors: say so, no traceback
        raise AglError(
            f"{file}: its policy.pth is not plain tensors ({str(exc).splitlines()[0][:160]}); "
            f"nothing in it was run"
        ) from None
    try:
        policy = policy_class(
            entries["observation_space"], entries["action_space"], lambda _: 0.0, **kwargs
        )
        policy.load_state_dict(state)
    except Exception as exc:  # spaces, settings and weights that do not fit one another
        raise AglError(
            f"{file}: its policy cannot be rebuilt from its spaces, settings and weights "
            f"({type(exc).__name__}: {str(exc)[:160]})"
        ) from None
    return policy.to("cpu").eval()


def check_recorded_zip(agent_doc: dict[str, Any], kwargs: dict[str, Any], where: str) -> None:
    """Before a recorded ``sb3`` run is rebuilt (``reproduce``, ``submit --reproduce``): the
    model zip at ``kwargs["path"]`` has the sha256 the results file records
    (``agent.config.sha256``), so a zip swapped after the run is refused before it is opened."""
    from agl_bench.data.io import sha256_file

    if "path" not in kwargs:
        return
    if not isinstance(kwargs["path"], str):
        raise AglError(
            f"{where}: agent.kwargs.path is {str(kwargs['path'])[:70]!r}, not the path of a model "
            f"zip; pass --checkpoint PATH with the zip the run loaded"
        )
    config = agent_doc.get("config")
    stated = config.get("sha256") if isinstance(config, dict) else None
    if not (isinstance(stated, str) and len(stated) == 64):
        raise AglError(
            f"{where}: agent.config.sha256 is {str(stated)[:70]!r}, not the sha256 of a model zip, "
            f"so the zip at {kwargs['path']!r} cannot be checked before it is loaded; run it again "
            f"with `agl-bench run --agent sb3` and reproduce that file"
        )
    file = model_file(kwargs["path"])
    here = sha256_file(file)
    if here != stated:
        raise AglError(
            f"{where}: agent.config.sha256={stated[:12]}..., but {file} has sha256 "
            f"{here[:12]}...: not the model zip the run loaded, and it was not opened; pass "
            f"--checkpoint PATH with that zip"
        )


class SB3Agent:
    """A stable-baselines3 / sb3-contrib policy as an agent (batched evaluator and gym loop).

    Args:
        model: A trained algorithm (``MaskablePPO``, ``PPO``, ``A2C``, ``DQN``...) or its
            ``policy``.
        path: Instead of ``model``: a model zip written by ``model.save(path)`` (what
            ``agl-bench run --agent sb3 --agent-args '{"path": ...}'`` passes).
        encoder: For policies trained on ``EmbeddingObservation``: the encoder it used (an
            encoder spec such as ``"default"``, or an encoder object).
        deterministic: Take the most probable valid action instead of sampling (then one trial).
        name: The agent's name in results (default ``sb3``).
    """

    privileged = False
    modalities = ("aerial", "ground", "text")
    #: ``reproduce --checkpoint`` names the model zip, passed as ``path``.
    checkpoint_argument = "path"
    #: Run by ``reproduce`` before the agent is built: the recorded zip's sha256.
    check_recorded = staticmethod(check_recorded_zip)

    def __init__(
        self,
        model: Any = None,
        path: str | os.PathLike[str] | None = None,
        encoder: Any = "default",
        deterministic: bool = False,
        name: str = "sb3",
    ) -> None:
        if (model is None) == (path is None):
            raise AglError(
                "SB3Agent needs a model (a trained algorithm or its policy) or path= (a model "
                "zip from model.save), exactly one of them"
            )
        self.name = str(name)
        self.path = None if path is None else str(path)
        if path is not None:
            from agl_bench.data.io import sha256_file

            self.policy = load_policy(path)
            self._sha256: str | None = sha256_file(model_file(path))
        else:
            self.policy = getattr(model, "policy", model)
            self._sha256 = None
        space = getattr(self.policy, "observation_space", None)
        from gymnasium import spaces

        if not isinstance(space, spaces.Dict) or "patch" not in space.spaces:
            raise AglError(
                f"SB3Agent takes policies trained on agl_bench/AGL-v0's Dict observation (or its "
                f"EmbeddingObservation wrapper); this policy observes {space}"
            )
        self.keys = tuple(k for k in KEYS if k in space.spaces)
        extra = sorted(set(space.spaces) - set(KEYS))
        if extra:
            raise AglError(f"the policy observes keys the env does not give: {extra}")
        patch = space.spaces["patch"]
        self.observation = "embeddings" if len(patch.shape or ()) == 1 else "pixels"
        self.deterministic = bool(deterministic)
        self.encoder_spec = encoder if isinstance(encoder, str) else str(encoder.name)
        self._encoder = None if isinstance(encoder, str) else encoder
        self.cache: Any = None
        self._memo: dict[bytes | str, np.ndarray] = {}
        self._kind = self._action_kind()
        #: Q-value policies and deterministic=True act without randomness: one trial.
        self.stochastic = not self.deterministic and self._kind == "distribution"

    # -- what the policy expects -------------------------------------------------------------------
    def _action_kind(self) -> str:
        if callable(getattr(self.policy, "get_distribution", None)):
            return "distribution"
        if hasattr(self.policy, "q_net"):
            return "q"
        if hasattr(self.policy, "quantile_net"):
            return "quantiles"
        raise AglError(
            f"SB3Agent acts from actor-critic policies (PPO, A2C, MaskablePPO) or Q-value "
            f"policies (DQN, QR-DQN); {type(self.policy).__name__} is neither"
        )

    def setup(self, spec: TaskSpec) -> None:
        from gymnasium import spaces

        self.spec = spec
        space = self.policy.observation_space.spaces
        position = space.get("position")
        if isinstance(position, spaces.MultiDiscrete) and tuple(int(v) for v in position.nvec) != (
            spec.grid.rows,
            spec.grid.cols,
        ):
            raise AglError(
                f"the policy was trained on a {position.nvec.tolist()} grid, but this run uses "
                f"{spec.grid.label()}; evaluate it on the grid it was trained on"
            )
        step = space.get("step")
        if isinstance(step, spaces.Discrete) and int(step.n) < spec.budget + 1:
            raise AglError(
                f"the policy observes steps 0..{int(step.n) - 1} (trained with B="
                f"{int(step.n) - 1}), but this run's budget is {spec.budget}; evaluate it with "
                f"--budget {int(step.n) - 1} or less"
            )
        if self.observation == "pixels":
            if "goal" in self.keys and spec.modality == "text":
                raise AglError(
                    "this policy observes pixels, and text goals are strings; train on "
                    "EmbeddingObservation to use text goals"
                )
            return
        if self.cache is None:
            from agl_bench.data.cache import EmbeddingCache

            if self._encoder is None:
                from agl_bench.encoders.base import make_encoder

                self._encoder = make_encoder(self.encoder_spec, device="cpu")
            dim = int(space["patch"].shape[0])
            if int(self._encoder.dim) != dim:
                raise AglError(
                    f"the policy observes {dim}-dim vectors, but encoder {self.encoder_spec!r} "
                    f"gives {self._encoder.dim}; pass the encoder it was trained with (encoder=)"
                )
            self.cache = EmbeddingCache(self._encoder)

    def config(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "policy": type(self.policy).__name__,
            "observation": self.observation,
            "keys": list(self.keys),
            "deterministic": self.deterministic,
        }
        if self.observation == "embeddings":
            out["encoder"] = self.encoder_spec
            if self._encoder is not None:
                out["encoder_id"] = str(self._encoder.encoder_id)
        if self.path is not None:
            out["path"] = Path(self.path).name
            out["sha256"] = self._sha256
        return out

    # -- acting ------------------------------------------------------------------------------------
    def _actions(self, obs: dict[str, np.ndarray], mask: np.ndarray, rng: Any) -> np.ndarray:
        import torch

        tensors, _ = self.policy.obs_to_tensor(obs)
        with torch.no_grad():
            if self._kind == "distribution":
                scores = self.policy.get_distribution(tensors).distribution.logits
            elif self._kind == "q":
                scores = self.policy.q_net(tensors)
            else:
                scores = self.policy.quantile_net(tensors).mean(dim=1)
        logits = scores.float().cpu().numpy()
        if self.deterministic or self._kind != "distribution":
            return sample_masked(logits, mask, None)
        return sample_masked(logits, mask, rng)

    def _vector(self, item: Any, modality: str) -> np.ndarray:
        """One observed patch, photo or text as the cache holds it (float16, as float32)."""
        from agl_bench.agents._features import as_cached

        raw = item if isinstance(item, str) else np.ascontiguousarray(item).tobytes()
        key: bytes | str = (
            modality + ":" + raw if isinstance(raw, str) else modality.encode() + b":" + raw
        )
        if key not in self._memo:
            if modality == "text":
                vec = self.cache.texts([str(item)])[0]
            else:
                assert self._encoder is not None
                vec = as_cached(self._encoder.encode(np.asarray(item)[None], modality)[0])
            self._memo[key] = np.asarray(vec, dtype=np.float32)
        return self._memo[key]

    def reset(self, observation: dict[str, Any], info: dict[str, Any], seed: int) -> None:
        self.rng = EpisodeRandom([seed])

    def act(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        obs: dict[str, np.ndarray] = {}
        for key in self.keys:
            value = observation[key]
            if self.observation == "embeddings" and key in ("patch", "goal"):
                modality = "aerial" if key == "patch" else self.spec.modality
                value = self._vector(value, modality)
            obs[key] = np.asarray(value)[None]
        mask = np.asarray(info["action_mask"], dtype=bool).reshape(1, 4)
        return int(self._actions(obs, mask, self.rng)[0])

    def reset_batch(self, batch: Any, seed: int) -> None:
        self.rng = batch.rng
        self._goals: Any = None
        if "goal" in self.keys:
            if self.observation == "embeddings":
                self._goals = batch.goal_vectors(self.cache)
            else:
                self._goals = np.asarray(batch.goals())

    def act_batch(self, batch: Any) -> np.ndarray:
        obs: dict[str, np.ndarray] = {}
        if "patch" in self.keys:
            obs["patch"] = (
                batch.patch_vectors(self.cache)
                if self.observation == "embeddings"
                else batch.patches()
            )
        if "goal" in self.keys:
            obs["goal"] = self._goals
        if "position" in self.keys:
            obs["position"] = np.array(batch.positions)
        if "step" in self.keys:
            obs["step"] = np.array(batch.steps)
        return self._actions(obs, np.asarray(batch.action_mask), batch.rng)
