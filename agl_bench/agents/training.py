"""Training the learned baselines: the ``train`` driver, a vectorised training world, selection on
val, resuming, and the registry of trainable agents.

A trainable agent is a function ``train(job: TrainJob) -> dict`` registered in :data:`TRAINERS`
by a lazy ``"module:function"`` target, so a later agent (GOMAA-Geo) plugs in with one line::

    TRAINERS.add("gomaa", "my_package.gomaa:train", "GOMAA-Geo planner")

Every trainer follows the protocol (PROTOCOL.md): tasks on the **train** split drawn from the
manifest's track's training distribution (distance-uniform on the paper track, uniform ordered
pairs of distinct cells on the search track:
:meth:`~agl_bench.data.episodes.TaskSampler.for_track`),
the dense reward, and checkpoints selected on **val** only, by the
official evaluator (:func:`agl_bench.run.evaluate.evaluate`, one trial). The test split is never
read.

:class:`VectorWorld` runs ``n`` training episodes at once as numpy arrays over the cached encoder
vectors of a split: the same moves, masks, rewards and termination as ``agl_bench/AGL-v0`` (a test
checks them step by step against the environment), without rendering pixels.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.agents._features import assemble
from agl_bench.agents.checkpoint import CheckpointConfig, load_last, save_last, save_weights
from agl_bench.core.errors import TrainingError
from agl_bench.core.protocol import (
    Grid,
    action_masks,
    step_batch,
)
from agl_bench.core.registry import Registry
from agl_bench.data.episodes import TaskSampler
from agl_bench.data.manifest import Manifest

#: Trainable agents: name -> ``"module:function"`` taking a :class:`TrainJob`.
TRAINERS: Registry[Any] = Registry("trainable agent")
TRAINERS.add("ppo", "agl_bench.agents.ppo:train", "MaskablePPO on the current observation")
TRAINERS.add("airloc", "agl_bench.agents.airloc:train", "AiRLoc: LSTM policy, REINFORCE")
TRAINERS.add("dit", "agl_bench.agents.dit:train", "Decision Transformer on shortest paths")
TRAINERS.add("gomaa", "agl_bench.agents.gomaa.train:train", "GOMAA-Geo: GASP, then the planner")
TRAINERS.add(
    "gomaa-goalblind",
    "agl_bench.agents.gomaa.train:train",
    "GOMAA-Geo retrained with the goal token masked (goal-blind)",
)
TRAINERS.add("llm-geo", "agl_bench.agents.gomaa.train:train", "GOMAA-Geo's GASP stage alone")
TRAINERS.add("gomaa-sparse", "agl_bench.agents.gomaa.train:train", "GOMAA-Geo, sparse reward")
TRAINERS.add("gomaa-nohistory", "agl_bench.agents.gomaa.train:train", "GOMAA-Geo, no history")
TRAINERS.add(
    "belief", "agl_bench.agents.belief.train:train", "belief search: the offset likelihood"
)


@dataclass(frozen=True)
class TrainJob:
    """One training run.

    Attributes:
        agent: Trainable agent name.
        manifest: The manifest (its train split trains, its val split selects).
        out: Checkpoint folder.
        steps: Training length: environment steps (PPO, AiRLoc) or gradient steps (DT).
        seed: Seed of everything random in the run.
        encoder: Encoder spec (default ``default``), or an encoder object (tests, notebooks).
        budget: Step budget B.
        eval_every: Steps between val evaluations (0: the agent's default).
        resume: Continue from ``out/last`` when it exists.
        progress: Show progress bars and log lines.
        options: Agent-specific settings (hyperparameters), recorded in the config.
        threads: Torch threads for the run, set once by :func:`train_agent` (None: leave
            torch's setting alone). ``agl-bench train --threads`` defaults to the machine's cores.
    """

    agent: str
    manifest: Manifest
    out: Path
    steps: int
    seed: int = 0
    encoder: Any = "default"
    budget: int = 10
    eval_every: int = 0
    resume: bool = True
    progress: bool = True
    options: dict[str, Any] = field(default_factory=dict)
    threads: int | None = None

    def log(self, message: str) -> None:
        if self.progress:
            from tqdm import tqdm

            tqdm.write(message, file=sys.stderr)  # above the progress bar, never through it
            sys.stderr.flush()


def make_encoder_for(job: TrainJob) -> Any:
    """The job's encoder: built from its spec on CPU, or the object given."""
    if not isinstance(job.encoder, str):
        return job.encoder
    from agl_bench.encoders.base import make_encoder

    return make_encoder(job.encoder, device="cpu")


class VectorWorld:
    """``n`` training episodes on one split's cached vectors, advanced together.

    Args:
        cells: ``(areas, rows, cols, dim)`` float32 observed-cell vectors.
        goal_cells: Same shape: the vectors goals are described by (aerial goals).
        grid: The grid.
        budget: Step budget B.
        n: Episodes run at once.
        rng: Random generator for tasks and areas.
        sampler: The training tasks (default distance-uniform, the paper track's;
            :meth:`from_split` passes the manifest's track's).
    """

    def __init__(
        self,
        cells: np.ndarray,
        goal_cells: np.ndarray,
        grid: Grid,
        budget: int,
        n: int,
        rng: np.random.Generator,
        sampler: TaskSampler | None = None,
    ) -> None:
        self.cells, self.goal_cells, self.grid, self.budget, self.n = (
            cells,
            goal_cells,
            grid,
            budget,
            n,
        )
        self.rng = rng
        self.sampler = sampler if sampler is not None else TaskSampler(grid)
        #: Truncate each episode at a length drawn uniformly in [C, B] instead of B (the public
        #: GOMAA-Geo code's planner training; off by default, which draws nothing extra).
        self.random_lengths = False
        self.limit = np.full(n, budget, dtype=np.int64)
        self.area = np.zeros(n, dtype=np.int64)
        self.pos = np.zeros((n, 2), dtype=np.int64)
        self.goal = np.zeros((n, 2), dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.visited = np.zeros((n, grid.rows * grid.cols), dtype=bool)
        self.goal_vec = np.zeros((n, cells.shape[-1]), dtype=np.float32)
        #: Return and length of each episode so far, kept by SB3's VecEnv over this world
        #: (``agents.ppo.vec_env``) for its rollout statistics; part of a resumed run's state.
        self.ep_return = np.zeros(n, dtype=np.float64)
        self.ep_length = np.zeros(n, dtype=np.int64)
        self.reset(np.ones(n, dtype=bool))

    @classmethod
    def from_split(
        cls,
        encoder: Any,
        manifest: Manifest,
        split: str,
        budget: int,
        n: int,
        rng: np.random.Generator,
    ) -> VectorWorld:
        from agl_bench.data.cache import EmbeddingCache, SplitEmbeddings

        emb = SplitEmbeddings(EmbeddingCache(encoder), manifest, split, "aerial")
        ids = list(manifest.areas(split))
        cells = np.stack([np.asarray(emb.cells.area(a), dtype=np.float32) for a in ids])
        assert emb.goal_cells is not None
        goals = np.stack([np.asarray(emb.goal_cells.area(a), dtype=np.float32) for a in ids])
        sampler = TaskSampler.for_track(manifest.grid, manifest.track)
        return cls(cells, goals, manifest.grid, budget, n, rng, sampler=sampler)

    def reset(self, which: np.ndarray) -> None:
        """Draw fresh tasks (:attr:`sampler`) on random areas for the episodes in ``which``."""
        idx = np.flatnonzero(which)
        if not len(idx):
            return
        starts, goals = self.sampler.sample_batch(self.rng, len(idx))
        self.area[idx] = self.rng.integers(len(self.cells), size=len(idx))
        self.pos[idx], self.goal[idx] = starts, goals
        self.steps[idx] = 0
        self.visited[idx] = False
        self.visited[idx, starts[:, 0] * self.grid.cols + starts[:, 1]] = True
        a, g = self.area[idx], self.goal[idx]
        self.goal_vec[idx] = self.goal_cells[a, g[:, 0], g[:, 1]]
        if self.random_lengths:
            c = np.abs(starts - goals).sum(axis=1)
            self.limit[idx] = self.rng.integers(c, self.budget + 1)

    def action_mask(self) -> np.ndarray:
        return action_masks(self.grid, self.pos)

    def features(self) -> np.ndarray:
        patch = self.cells[self.area, self.pos[:, 0], self.pos[:, 1]]
        return assemble(patch, self.goal_vec, self.pos, self.steps, self.grid, self.budget)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply ``actions``; returns ``(reward, terminated, truncated)`` (no automatic reset)."""
        step = step_batch(
            self.grid,
            self.pos,
            self.goal,
            actions,
            self.steps,
            self.limit,
            visited=self.visited,
            reward="dense",
        )
        assert step.reward is not None  # self.pos and self.steps were updated in place
        reward, reached, truncated = step.reward, step.terminated, step.truncated
        return reward, reached, truncated


def val_sr(agent: Any, manifest: Manifest, budget: int) -> dict[str, Any]:
    """Mean SR and SR per C of ``agent`` on the val split (one trial, seed 0)."""
    from agl_bench.run.evaluate import evaluate
    from agl_bench.score.scoring import score

    # The public salt: model selection is our own, repeatable measurement, not a trusted score.
    run = evaluate(agent, manifest, split="val", budget=budget, trials=1, seed=0, salt="")
    # The track decides what "SR" is: the mean over C (paper) or pooled (search).
    metrics = score(run.records, manifest.distances, track=getattr(manifest, "track", None))
    per = {c: m["sr"] for c, m in metrics["per_distance"].items()}
    return {"sr": metrics["sr"], "per_distance": per}


LOG_FOLDER = "logs"
CSV_LOG = "train_log.csv"


def _latest_values() -> Any:
    """An SB3 logger output that keeps the last value of every scalar (for the CSV rows)."""
    from stable_baselines3.common.logger import KVWriter

    class LatestValues(KVWriter):
        def __init__(self) -> None:
            self.values: dict[str, float] = {}

        def write(self, key_values: dict[str, Any], key_excluded: Any, step: int = 0) -> None:
            for key, value in key_values.items():
                if isinstance(value, int | float | np.floating | np.integer) and not isinstance(
                    value, bool
                ):
                    self.values[key] = float(value)

        def close(self) -> None:
            pass

    return LatestValues()


class TrainMonitor:
    """What a training run shows and leaves behind, besides its checkpoints.

    * a tqdm bar over the run's steps with rate and ETA (stderr; off with ``progress=False``);
    * TensorBoard event files in ``OUT/logs`` through stable-baselines3's logger: SB3 trainers
      log their own ``train/*`` and ``rollout/*`` scalars into it (``model.set_logger``), the
      other trainers their loss, and every validation adds ``val/sr`` and ``val/sr_C<C>``;
    * ``OUT/train_log.csv``: one row per validation (step, seconds, val SR, val SR per C or
      bin, best so far, and the last training scalars), rewritten from the run's history at
      each validation so that a resumed run continues the same file.

    ``tensorboard --logdir OUT/logs`` shows the run.
    """

    def __init__(self, job: TrainJob, start: int) -> None:
        from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat
        from tqdm import tqdm

        self.job = job
        self.folder = job.out / LOG_FOLDER
        self.folder.mkdir(parents=True, exist_ok=True)
        self.latest = _latest_values()
        outputs: list[Any] = [self.latest]
        try:
            outputs.append(TensorBoardOutputFormat(str(self.folder)))
        except (AssertionError, ImportError):  # tensorboard missing: the CSV still records
            job.log("note: tensorboard is not installed (pip install tensorboard); CSV log only")
        self.logger = Logger(str(self.folder), outputs)
        self.bar = tqdm(
            total=job.steps,
            initial=min(start, job.steps),
            unit="step",
            desc=f"train {job.agent}",
            disable=not job.progress,
            dynamic_ncols=True,
            file=sys.stderr,
        )

    def advance(self, step: int, scalars: dict[str, float] | None = None) -> None:
        """The run is at ``step``; ``scalars`` (e.g. ``{"train/loss": 0.3}``) go to TensorBoard."""
        self.bar.update(max(0, min(step, self.job.steps) - self.bar.n))
        if scalars:
            for key, value in scalars.items():
                self.logger.record(key, float(value))
            self.logger.dump(step)

    def flush(self, step: int) -> None:
        """Write scalars recorded but not yet dumped (SB3 records ``train/*`` after its dump)."""
        if self.logger.name_to_value:
            self.logger.dump(step)

    def validated(self, step: int, scores: dict[str, Any], best: float, best_step: int) -> None:
        self.logger.record("val/sr", float(scores["sr"]))
        for c, value in scores["per_distance"].items():
            self.logger.record(f"val/sr_C{c}", float(value))
        self.logger.record("val/best_sr", float(best))
        self.logger.dump(step)
        self.bar.set_postfix_str(f"val SR {scores['sr']:.3f}, best {best:.3f} @ {best_step}")

    def write_csv(self, history: list[dict[str, Any]]) -> None:
        import csv
        import io

        from agl_bench.data.io import atomic_write_text

        per = sorted({str(c) for h in history for c in h.get("per_distance", {})}, key=_c_order)
        train_keys = sorted({k for h in history for k in h.get("train", {})})
        columns = ["step", "seconds", "val_sr", *[f"val_sr_C{c}" for c in per], "best_sr"]
        columns += ["best_step", *train_keys]
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(columns)
        best, best_step = -1.0, 0
        for h in history:
            if h["sr"] > best:
                best, best_step = float(h["sr"]), int(h["step"])
            row = [h["step"], h.get("seconds", ""), h["sr"]]
            row += [h.get("per_distance", {}).get(c, "") for c in per]
            row += [best, best_step, *[h.get("train", {}).get(k, "") for k in train_keys]]
            writer.writerow(row)
        atomic_write_text(self.job.out / CSV_LOG, buffer.getvalue())

    def close(self) -> None:
        self.bar.close()
        self.logger.close()


def _c_order(label: str) -> tuple[int, str]:
    head = label.split("-")[0]
    return (int(head), label) if head.isdigit() else (10**6, label)


class Selector:
    """Val-based checkpoint selection, periodic saving and resuming for one :class:`TrainJob`.

    Args:
        job: The run.
        base: The checkpoint config without training outcome (``train`` is filled in here).
        make_agent: Builds an evaluable agent from the in-memory model and a config.
    """

    def __init__(
        self,
        job: TrainJob,
        base: CheckpointConfig,
        make_agent: Callable[[CheckpointConfig], Any],
    ) -> None:
        self.job, self.base, self.make_agent = job, base, make_agent
        self.best = -1.0
        self.best_step = 0
        self.history: list[dict[str, Any]] = []
        self.seconds = 0.0
        self.t0 = time.perf_counter()
        self.resumed_from = 0
        self._monitor: TrainMonitor | None = None

    @property
    def monitor(self) -> TrainMonitor:
        """The run's progress bar and logs (:class:`TrainMonitor`), opened on first use."""
        if self._monitor is None:
            self._monitor = TrainMonitor(self.job, self.resumed_from)
        return self._monitor

    def advance(self, step: int, scalars: dict[str, float] | None = None) -> None:
        """Report training progress (the bar) and training scalars (TensorBoard)."""
        self.monitor.advance(step, scalars)

    def identity(self) -> dict[str, Any]:
        b = self.base
        return {
            "agent": b.agent,
            "encoder_id": b.encoder_id,
            "manifest_sha256": b.manifest_sha256,
            "grid": list(b.grid),
            "budget": b.budget,
            "model": b.model,
            "seed": self.job.seed,
        }

    def resume(self) -> dict[str, Any] | None:
        """The saved state to continue from (None: start afresh)."""
        if not self.job.resume:
            return None
        found = load_last(self.job.out)
        if found is None:
            return None
        state, progress = found
        if progress.get("identity") != self.identity():
            raise TrainingError(
                f"{self.job.out}/last holds a run with other settings "
                f"({progress.get('identity')}); pass another --out, or --no-resume to overwrite"
            )
        self._check_progress(progress)
        saved_step = state.get("step", progress["step"])
        if saved_step != progress["step"]:
            raise TrainingError(
                f"{self.job.out}/last/state.pt (step {saved_step!r:.20}) and progress.json (step "
                f"{progress['step']}) are from different checkpoints (the run was stopped while "
                f"saving); pass --no-resume to train afresh, or another --out"
            )
        self.best = float(progress["best"])
        self.best_step = int(progress["best_step"])
        self.history = list(progress["history"])
        self.seconds = float(progress["seconds"])
        self.resumed_from = int(progress["step"])
        self.job.log(f"resuming {self.base.agent} from step {self.resumed_from} ({self.job.out})")
        return dict(state, step=self.resumed_from)

    def _check_progress(self, progress: dict[str, Any]) -> None:
        """Refuse a damaged or edited ``last/progress.json`` with what is wrong and the fix,
        before any of it is used (a resumed run trusts its step, best and history)."""
        import math

        where = f"{self.job.out}/last/progress.json"

        def bad(what: str) -> TrainingError:
            return TrainingError(
                f"{where} is damaged: {what}; pass --no-resume to train afresh (the finished "
                f"checkpoint in {self.job.out} is kept until a better one replaces it), or "
                f"another --out"
            )

        def whole(key: str, value: Any, low: int, high: int) -> int:
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise bad(f"{key}={value!r:.60} is not a whole number in {low}..{high}")
            return value

        def ratio(key: str, value: Any) -> float:
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not number or not math.isfinite(value) or not -1.0 <= value <= 1.0:
                raise bad(f"{key}={value!r:.60} is not a success ratio (or -1 before any)")
            return float(value)

        missing = [
            k for k in ("step", "best", "best_step", "history", "seconds") if k not in progress
        ]
        if missing:
            raise bad(f"it lacks {missing}")
        step = whole("step", progress["step"], 0, 10**12)
        ratio("best", progress["best"])
        whole("best_step", progress["best_step"], 0, step)
        seconds = progress["seconds"]
        if (
            isinstance(seconds, bool)
            or not isinstance(seconds, int | float)
            or not math.isfinite(seconds)
            or seconds < 0
        ):
            raise bad(f"seconds={seconds!r:.60} is not a duration")
        history = progress["history"]
        if not isinstance(history, list) or len(history) > 1_000_000:
            raise bad("history is not a list of validation points")
        for i, h in enumerate(history):
            if not isinstance(h, dict) or "step" not in h or "sr" not in h:
                raise bad(f"history[{i}] is not a validation point {{step, sr, ...}}")
            whole(f"history[{i}].step", h["step"], 0, step)
            ratio(f"history[{i}].sr", h["sr"])

    def config(self, step: int) -> CheckpointConfig:
        train = {
            "steps": step,
            "seed": self.job.seed,
            "selected_step": self.best_step,
            "val_sr": self.best,
            "val_history": self.history,
            "seconds": round(self.elapsed(), 1),
            "options": self.job.options,
            "split_trained": "train",
            "split_selected": "val",
            "task_sampling": self.job.manifest.track.training,
        }
        return CheckpointConfig(**{**self.base.to_json(), "grid": self.base.grid, "train": train})

    def elapsed(self) -> float:
        return self.seconds + time.perf_counter() - self.t0

    def checkpoint(
        self,
        step: int,
        model: Any,
        extra_state: dict[str, Any] | Callable[[], dict[str, Any]],
    ) -> float:
        """Score ``model`` on val, keep it when best, save the resumable state; returns val SR.

        ``extra_state`` is what the trainer needs to resume besides the weights (its optimiser,
        :func:`random_state`), or a function returning it, called after validation so that the
        random state saved is the one the uninterrupted run continues from."""
        was_training = getattr(model, "training", False)
        model.eval()
        # the bar stands still while val runs: say so rather than show a stale rate and ETA
        self.monitor.bar.set_postfix_str(f"validating on val at step {step}...", refresh=True)
        agent = self.make_agent(self.config(step))
        scores = val_sr(agent, self.job.manifest, self.job.budget)
        if was_training:
            model.train()
        self.monitor.flush(step)
        train = {k: v for k, v in self.monitor.latest.values.items() if not k.startswith("val/")}
        self.history.append(
            {"step": step, **scores, "seconds": round(self.elapsed(), 1), "train": train}
        )
        improved = scores["sr"] > self.best
        if improved:
            self.best, self.best_step = float(scores["sr"]), step
        state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        if improved:
            save_weights(self.job.out, state, self.config(step))
        progress = {
            "identity": self.identity(),
            "step": step,
            "best": self.best,
            "best_step": self.best_step,
            "history": self.history,
            "seconds": self.elapsed(),
        }
        extra = extra_state() if callable(extra_state) else extra_state
        save_last(self.job.out, {"model": state, **extra, "step": step}, progress)
        self.monitor.advance(step)
        self.monitor.validated(step, scores, self.best, self.best_step)
        self.monitor.write_csv(self.history)
        self.job.log(
            f"[{self.base.agent}] step {step:>8}  val SR {scores['sr']:.4f}  best "
            f"{self.best:.4f} @ {self.best_step}  ({self.elapsed():.0f} s)"
        )
        return float(scores["sr"])

    def finish(self, step: int) -> dict[str, Any]:
        """Rewrite config.json with the final training record; returns it."""
        from agl_bench.agents.checkpoint import load_weights

        _, state = load_weights(self.job.out)
        config = self.config(step)
        save_weights(self.job.out, state, config)
        if self._monitor is not None:
            self._monitor.close()
            self._monitor = None
        return config.train


def restore(saved: dict[str, Any] | None, net: Any, optim: Any, where: Any = "") -> None:
    """Load a resumed run's weights and optimiser state (what :meth:`Selector.resume` returned,
    saved as ``{"model": ..., "optimizer": ...}``); nothing for a fresh run. A state that lacks
    them or does not fit this network (another run's, an edited file) is a
    :class:`TrainingError` naming ``where`` (the run's folder) and ``--no-resume``."""
    if not saved:
        return
    place = f"{where}/last/state.pt" if where else "last/state.pt"
    fix = "pass --no-resume to train afresh, or another --out"
    missing = [k for k in ("model", "optimizer") if not isinstance(saved.get(k), dict)]
    if missing:
        raise TrainingError(f"{place} holds no {' or '.join(missing)} state to resume; {fix}")
    try:
        net.load_state_dict(saved["model"])
        optim.load_state_dict(saved["optimizer"])
    except (RuntimeError, KeyError, ValueError, TypeError, IndexError) as exc:
        first = (str(exc).splitlines() or [""])[0][:160]
        raise TrainingError(
            f"{place} does not fit this network ({type(exc).__name__}: {first}); {fix}"
        ) from None


#: Arrays of a training world that never change in a run (the split's vectors): not saved.
_WORLD_CONSTANTS = ("cells", "goal_cells")


def _world_arrays(world: Any) -> dict[str, np.ndarray]:
    return {
        k: v
        for k, v in vars(world).items()
        if isinstance(v, np.ndarray) and k not in _WORLD_CONSTANTS
    }


def _generator_state(g: Any) -> Any:
    import torch

    if isinstance(g, torch.Generator):
        return g.get_state()
    return json.dumps(g.bit_generator.state)


def random_state(world: Any = None, sb3: Any = None, **generators: Any) -> dict[str, Any]:
    """Everything random a resumed run needs to go on exactly as the uninterrupted one would:
    torch's, numpy's and Python's global generators (stable-baselines3 draws its actions from
    torch's and its minibatches from numpy's), the trainer's own ``generators`` (numpy
    ``Generator`` or ``torch.Generator``, by name), the training ``world``'s episodes in flight
    and its generator, and an SB3 model's last observation. Saved by :meth:`Selector.checkpoint`
    beside the weights (``{"random": ...}``); :func:`restore_random` puts it back."""
    import random

    import torch

    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    out: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": json.dumps([kind, np.asarray(keys).tolist(), pos, has_gauss, cached]),
        "python": json.dumps([version, list(internal), gauss_next]),
        "generators": {name: _generator_state(g) for name, g in generators.items()},
    }
    if world is not None:
        out["world"] = {k: torch.from_numpy(v.copy()) for k, v in _world_arrays(world).items()}
        out["world_rng"] = json.dumps(world.rng.bit_generator.state)
    if sb3 is not None:
        out["sb3"] = {
            "last_obs": torch.from_numpy(np.array(sb3._last_obs)),
            "episode_starts": torch.from_numpy(np.array(sb3._last_episode_starts)),
            "n_updates": int(sb3._n_updates),
            "episode_num": int(sb3._episode_num),
            "ep_info": json.dumps(list(sb3.ep_info_buffer or [])),
            "ep_success": json.dumps([bool(s) for s in (sb3.ep_success_buffer or [])]),
        }
    return {"random": out}


def restore_random(
    saved: dict[str, Any] | None, where: Any, world: Any = None, sb3: Any = None, **generators: Any
) -> None:
    """Put back what :func:`random_state` saved (nothing for a fresh run). A state saved before
    random states were (an earlier release) resumes reseeded, with a note that it will differ from
    an uninterrupted run; a damaged or edited one is a :class:`TrainingError` naming the entry and
    ``--no-resume``."""
    import random

    import torch

    if not saved:
        return
    place = f"{where}/last/state.pt"
    block = saved.get("random")
    if block is None:
        print(
            f"note: {place} was saved without the run's random state (an earlier release): the "
            f"resumed run is reseeded at step {saved.get('step')} and will differ from an "
            f"uninterrupted one; pass --no-resume for a run that can be reproduced exactly",
            file=sys.stderr,
        )
        return

    def bad(key: str, why: str) -> TrainingError:
        return TrainingError(
            f"{place} holds a damaged random state: random.{key} {why}; pass --no-resume to "
            f"train afresh, or another --out"
        )

    def entry(container: Any, key: str, label: str) -> Any:
        if not isinstance(container, dict) or key not in container:
            raise bad(label, "is missing")
        return container[key]

    def tensor_like(value: Any, like: Any, label: str) -> Any:
        if (
            not isinstance(value, torch.Tensor)
            or value.dtype != like.dtype
            or tuple(value.shape) != tuple(like.shape)
        ):
            raise bad(label, f"is not a {like.dtype} tensor of shape {tuple(like.shape)}")
        return value

    def parsed(value: Any, label: str) -> Any:
        try:
            return json.loads(value)
        except (TypeError, ValueError):
            raise bad(label, "is not the JSON of a generator state") from None

    def apply(label: str, setter: Callable[[], Any]) -> None:
        try:
            setter()
        except (TypeError, ValueError, KeyError, IndexError, RuntimeError, OverflowError):
            raise bad(label, "does not fit the generator") from None

    state = tensor_like(entry(block, "torch", "torch"), torch.get_rng_state(), "torch")
    apply("torch", lambda: torch.set_rng_state(state))

    def fields(label: str, n: int) -> list[Any]:
        value = parsed(entry(block, label, label), label)
        if not isinstance(value, list) or len(value) != n:
            raise bad(label, f"is not a list of {n} fields")
        return value

    kind, keys, pos, has_gauss, cached = fields("numpy", 5)
    apply(
        "numpy",
        lambda: np.random.set_state(
            (kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached)
        ),
    )
    version, internal, gauss_next = fields("python", 3)
    apply("python", lambda: random.setstate((version, tuple(internal), gauss_next)))
    mine = entry(block, "generators", "generators")
    for name, g in generators.items():
        value = entry(mine, name, f"generators.{name}")
        label = f"generators.{name}"
        if isinstance(g, torch.Generator):
            apply(label, partial(g.set_state, tensor_like(value, g.get_state(), label)))
        else:
            apply(label, partial(setattr, g.bit_generator, "state", parsed(value, label)))
    if world is not None:
        arrays = entry(block, "world", "world")
        current = _world_arrays(world)
        if not isinstance(arrays, dict):
            raise bad("world", "is not a mapping of arrays")
        for key, array in current.items():  # every array there, of this world's shape
            tensor_like(entry(arrays, key, f"world.{key}"), torch.from_numpy(array), f"world.{key}")
        for key, value in arrays.items():
            if key in current:
                setattr(world, key, value.numpy().copy())
            elif isinstance(key, str) and getattr(world, key, 0) is None:
                if not isinstance(value, torch.Tensor):
                    raise bad(f"world.{key}", "is not a tensor")
                setattr(world, key, value.numpy().copy())  # filled lazily (latents)
            else:
                raise bad(f"world.{str(key)[:40]}", "is not part of this training world")
        doc = parsed(entry(block, "world_rng", "world_rng"), "world_rng")
        apply("world_rng", lambda: setattr(world.rng.bit_generator, "state", doc))
    if sb3 is not None:
        part = entry(block, "sb3", "sb3")
        n_envs = sb3.env.num_envs
        dim = sb3.observation_space.shape
        obs = entry(part, "last_obs", "sb3.last_obs")
        tensor_like(obs, torch.zeros((n_envs, *dim), dtype=torch.float32), "sb3.last_obs")
        starts = entry(part, "episode_starts", "sb3.episode_starts")
        tensor_like(starts, torch.zeros(n_envs, dtype=torch.bool), "sb3.episode_starts")
        counts = [entry(part, k, f"sb3.{k}") for k in ("n_updates", "episode_num")]
        if not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts):
            raise bad("sb3", "holds counts that are not whole numbers")
        from collections import deque

        infos = parsed(entry(part, "ep_info", "sb3.ep_info"), "sb3.ep_info")
        success = parsed(entry(part, "ep_success", "sb3.ep_success"), "sb3.ep_success")
        window = int(sb3._stats_window_size)
        ok = (
            isinstance(infos, list)
            and len(infos) <= window
            and all(isinstance(i, dict) and set(i) == {"r", "l"} for i in infos)
            and isinstance(success, list)
            and len(success) <= window
            and all(isinstance(s, bool) for s in success)
        )
        if not ok:
            raise bad("sb3", "holds episode statistics that are not SB3's")
        sb3._last_obs = obs.numpy().copy()
        sb3._last_episode_starts = starts.numpy().copy()
        sb3._n_updates, sb3._episode_num = counts
        sb3.ep_info_buffer = deque(infos, maxlen=window)
        sb3.ep_success_buffer = deque(success, maxlen=window)


def base_config(job: TrainJob, encoder: Any, model: dict[str, Any]) -> CheckpointConfig:
    grid = job.manifest.grid
    return CheckpointConfig(
        agent=job.agent,
        encoder=job.encoder if isinstance(job.encoder, str) else str(encoder.name),
        encoder_id=encoder.encoder_id,
        embed_dim=int(encoder.dim),
        manifest_id=job.manifest.id,
        manifest_sha256=job.manifest.sha256,
        grid=(grid.rows, grid.cols),
        budget=job.budget,
        model=model,
    )


#: What a training run writes into its ``--out`` folder (and nothing else).
TRAIN_FILES = frozenset(
    {"config.json", "model.safetensors", "train_log.csv", "logs", "last", "gasp"}
)


def check_train_out(out: Path, agent: str) -> None:
    """Refuse an ``--out`` folder that holds anything but a training run of ``agent``: a link,
    a file, a foreign entry (a user's file, another tool's output), or a checkpoint whose
    ``config.json`` names another agent (or is not a checkpoint's). A run of the same agent
    there is resumed or replaced as ``--no-resume`` says."""
    if out.is_symlink():
        raise TrainingError(f"--out {out} is a symbolic link; give the folder itself")
    if not out.exists():
        return
    if not out.is_dir():
        raise TrainingError(f"--out {out} is a file; give a folder for the checkpoint")
    entries = sorted(p.name for p in out.iterdir())
    foreign = [n for n in entries if n not in TRAIN_FILES]
    if foreign:
        raise TrainingError(
            f"--out {out} holds {foreign[0]!r}, which a training run does not write; train into "
            f"a new or empty folder (nothing there was changed)"
        )
    config = out / "config.json"
    if config.exists():
        try:
            stated = json.loads(config.read_text(encoding="utf-8")).get("agent")
        except (OSError, ValueError, AttributeError):
            stated = None
        if stated != agent:
            what = (
                f"a checkpoint of agent {stated!r}" if isinstance(stated, str) else "a config.json"
            )
            raise TrainingError(
                f"--out {out} holds {what} that this {agent!r} run would overwrite; train into "
                f"a new or empty folder (nothing there was changed)"
            )


def train_agent(job: TrainJob) -> dict[str, Any]:
    """Run the trainer registered for ``job.agent``; returns its training record."""
    if job.agent not in TRAINERS:
        from agl_bench.core.errors import unknown

        raise unknown("trainable agent", job.agent, TRAINERS)
    if job.steps < 1:
        raise TrainingError(f"--steps must be >= 1, got steps={job.steps}")
    for split in ("train", "val"):
        if split not in job.manifest.splits:
            raise TrainingError(
                f"manifest {job.manifest.id} has no {split!r} split; training needs train (tasks) "
                f"and val (checkpoint selection); build one with `agl-bench build`"
            )
    if job.threads is not None:
        if job.threads < 1:
            raise TrainingError(f"--threads must be >= 1, got threads={job.threads}")
        import torch

        torch.set_num_threads(job.threads)  # once per run; agents never set it
    from agl_bench.agents.options import check_train_options

    check_train_options(job.agent, job.options)  # before anything is written
    check_train_out(job.out, job.agent)
    job.out.mkdir(parents=True, exist_ok=True)
    trainer = TRAINERS.get(job.agent)
    _seed_globals(job.seed)
    return dict(trainer(job))


def _seed_globals(seed: int) -> None:
    """Seed torch's, numpy's and Python's global generators from the run's seed before the
    trainer builds its networks, so that their initial weights are a function of ``--seed``, not
    of what ran before in the process (a notebook training twice got two different runs)."""
    import random

    import torch

    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)
