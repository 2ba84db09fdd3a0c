"""The gymnasium environment ``agl_bench/AGL-v0``.

Observation (a ``Dict``):

* ``patch``: the ``(h, w, 3)`` uint8 patch of the cell the agent stands on;
* ``goal``: the goal description: the goal cell's aerial patch (``modality="aerial"``; for xBD the
  pre-disaster patch), a ground-level photo resized to the patch size (``"ground"``), or a string
  (``"text"``, a ``Text`` space);
* ``position``: ``(row, col)`` of the agent;
* ``step``: the number of steps taken so far.

``info`` holds ``action_mask`` (bool, 4), ``step``, ``position``, an opaque ``episode_token``
(a salted hash of the episode: the same within an episode, meaningless outside this env object)
and, after a step, ``valid_action`` and ``success``. Nothing in it names the episode, its area, its
distance or the goal's cell: an agent sees only what the protocol says it observes. An environment
made with ``privileged=True`` (for the oracle; results mark such runs) adds ``episode_id``,
``area_id``, ``goal_position`` and ``distance``. Code that drives the env itself (not an agent)
reads the current episode from ``env.unwrapped.task``.

Actions: ``0 up``, ``1 right``, ``2 down``, ``3 left``. Rewards and termination follow
``agl_bench.core.protocol``: the episode terminates on reaching the goal and is truncated after
``budget`` steps.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import string
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agl_bench.core.errors import ManifestError, ProtocolError
from agl_bench.core.limits import MAX_BUDGET, check_range
from agl_bench.core.protocol import (
    Grid,
    RewardKind,
    check_budget,
    check_modality,
    step_one,
)
from agl_bench.core.specs import Episode
from agl_bench.data.areas import AreaStore
from agl_bench.data.episodes import TaskSampler
from agl_bench.data.manifest import Manifest

ENV_ID = "agl_bench/AGL-v0"
TEXT_MAX_LENGTH = 4096


class AGLEnv(gym.Env[dict[str, Any], int]):
    """Active geo-localization over one manifest split.

    Args:
        manifest: A manifest folder (``~`` expanded), a manifest id such as
            ``synthetic-5x5-v3`` (as ``--manifest`` takes it: under ``$AGL_BENCH_HOME/manifests``,
            the default synthetic ids built on first use), a loaded
            :class:`~agl_bench.data.manifest.Manifest`, or None: the command line's default manifest
            (``synthetic-5x5-v3``, built on first use).
        split: ``train``, ``val`` or ``test``.
        budget: Step budget B (default: the manifest's track's budget for its grid: 10 on the
            paper track's 5 x 5, 14 on the search track's 8 x 8).
        modality: Goal modality: ``aerial``, ``ground`` or ``text``.
        reward: ``dense`` (default) or ``sparse``.
        distances: Restrict fixed episodes to these distances (evaluation splits).
        task_sampling: ``"episodes"`` draws one of the split's fixed episodes on a plain reset;
            ``"distance-uniform"`` draws a fresh distance-uniform task on a random area of the
            split, ``"uniform-pairs"`` a task uniform among ordered pairs of distinct cells
            (the only choices on ``train``; the default there is the manifest's track's
            training distribution: distance-uniform on the paper track, uniform-pairs on the
            search track).
        privileged: Put the goal position in ``info`` (for privileged agents such as the oracle).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}  # noqa: RUF012 (gymnasium API)

    def __init__(
        self,
        manifest: str | os.PathLike[str] | Manifest | None = None,
        split: str = "test",
        budget: int | None = None,
        modality: str = "aerial",
        reward: RewardKind = "dense",
        distances: tuple[int, ...] | list[int] | None = None,
        task_sampling: str | None = None,
        privileged: bool = False,
        render_mode: str | None = None,
    ) -> None:
        self.manifest = manifest if isinstance(manifest, Manifest) else _resolve(manifest)
        info = self.manifest.check_split(split)
        if budget is None:
            budget = self.manifest.track.budget_for(self.manifest.grid)
        check_budget(budget)  # a whole number (numpy's too) >= 1
        check_range("budget", int(budget), 1, MAX_BUDGET)
        check_modality(modality)
        if modality not in self.manifest.modalities:
            raise ProtocolError(
                f"manifest {self.manifest.id} has no {modality!r} goals; it has: "
                f"{', '.join(self.manifest.modalities)}"
            )
        if reward not in ("dense", "sparse"):
            raise ProtocolError(f"reward must be 'dense' or 'sparse', got reward={reward!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ProtocolError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.split, self.budget, self.modality, self.reward_kind = split, budget, modality, reward
        self.privileged, self.render_mode = privileged, render_mode
        self.grid: Grid = self.manifest.grid
        self.store = AreaStore(self.manifest)
        self.area_ids = list(self.manifest.areas(split))
        if not self.area_ids:
            raise ManifestError(f"split {split!r} of manifest {self.manifest.id} has no areas")
        if task_sampling is None:
            task_sampling = "episodes" if info.episodes else self.manifest.track.training
        if task_sampling not in ("episodes", "distance-uniform", "uniform-pairs"):
            raise ProtocolError(
                f"task_sampling must be 'episodes', 'distance-uniform' or 'uniform-pairs', got "
                f"{task_sampling!r}"
            )
        self.task_sampling = task_sampling
        self.episode_list: list[Episode] = []
        if info.episodes:
            self.episode_list = self.manifest.episodes(split)
            if distances is not None:
                wanted = {int(d) for d in distances}
                missing = wanted - set(self.manifest.distances)
                if missing:
                    raise ProtocolError(
                        f"manifest {self.manifest.id} has no episodes at C={sorted(missing)}; its "
                        f"distances are {list(self.manifest.distances)}"
                    )
                self.episode_list = [e for e in self.episode_list if e.distance in wanted]
        elif task_sampling == "episodes":
            raise ProtocolError(
                f"split {split!r} has no fixed episodes; use distance-uniform or uniform-pairs"
            )
        self._episode_index = {e.episode_id: i for i, e in enumerate(self.episode_list)}
        sampling = "uniform-pairs" if task_sampling == "uniform-pairs" else "distance-uniform"
        self.sampler = TaskSampler(self.grid, sampling=sampling)

        first = self.manifest.areas(split)[self.area_ids[0]]
        self.patch_shape = (first.cell_px[0], first.cell_px[1], 3)
        patch_space = spaces.Box(0, 255, self.patch_shape, dtype=np.uint8)
        goal_space: spaces.Space[Any]
        if modality == "text":
            goal_space = spaces.Text(TEXT_MAX_LENGTH, min_length=0, charset=self._charset())
        else:
            goal_space = spaces.Box(0, 255, self.patch_shape, dtype=np.uint8)
        self.observation_space = spaces.Dict(
            {
                "patch": patch_space,
                "goal": goal_space,
                "position": spaces.MultiDiscrete([self.grid.rows, self.grid.cols]),
                "step": spaces.Discrete(budget + 1),
            }
        )
        self.action_space: spaces.Discrete = spaces.Discrete(4)  # type: ignore[assignment]
        self._task: Episode | None = None
        self._salt = secrets.token_hex(16)
        #: Blank every patch and goal (the agent checker's leak test); never for real runs.
        self.blank_observations = False

    # -- gymnasium API -----------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode.

        ``options`` may hold one of ``episode_id`` or ``episode_index`` (a fixed episode of the
        split), or ``task`` (a dict with ``start`` and ``goal``, and optionally ``area_id``,
        ``window``, ``text``, ``ground``, ``episode_id``), to choose the episode. Anything else
        (another type, an unknown key, a fractional or out-of-range cell, a window that does
        not fit the area) raises :class:`~agl_bench.core.errors.ProtocolError` naming it.
        """
        super().reset(seed=seed)
        self._task = self._choose(options or {})
        task = self._task
        self._cells = self.store.cells(task.area_id)
        self._pos = task.start
        self._step = 0
        self._visited = {task.start}
        self._path = [self._cell_index(task.start)]
        self._done = False
        self._goal_obs = self._make_goal(task)
        self._token = hashlib.sha256(f"{self._salt}|{task.episode_id}".encode()).hexdigest()[:16]
        return self._obs(), self._info()

    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self._task is None or self._done:
            raise gym.error.ResetNeeded("call reset() before step() (the episode has ended)")
        if not self.action_space.contains(action) and not (
            isinstance(action, int | np.integer) and 0 <= int(action) < 4
        ):
            raise ProtocolError(f"action must be 0..3 (up, right, down, left), got {action!r}")
        task = self._task
        new, valid, self._step, reached, truncated, reward = step_one(
            self.grid,
            self._pos,
            task.goal,
            int(action),
            self._step,
            self.budget,
            self._visited,
            self.reward_kind,
        )
        self._pos = new
        self._path.append(self._cell_index(new))
        terminated = reached
        self._done = terminated or truncated
        info = self._info()
        info["valid_action"] = valid
        info["success"] = reached
        return self._obs(), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._task is None:
            return None
        from agl_bench.score.render import draw_path

        image = self.store.image(self._task.area_id)
        cells = self.store.area(self._task.area_id).cells
        return draw_path(image, self.grid, self._path, self._task, self._task.window, cells)

    def action_masks(self) -> np.ndarray:
        """The valid actions at the current cell, ``(4,)`` bool (what ``info["action_mask"]``
        holds): the method sb3-contrib's ``MaskablePPO`` and ``ActionMasker`` look for, so
        ``MaskablePPO("MultiInputPolicy", env)`` masks invalid moves with no wrapper."""
        if self._task is None:
            raise gym.error.ResetNeeded("call reset() before action_masks()")
        return self.grid.action_mask(*self._pos)

    # -- helpers -----------------------------------------------------------------------------------
    @property
    def task(self) -> Episode:
        if self._task is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._task

    @property
    def path(self) -> list[int]:
        """Visited cells (indices on the agent's grid), start first."""
        return list(self._path)

    def _cell_index(self, pos: tuple[int, int]) -> int:
        return pos[0] * self.grid.cols + pos[1]

    def _choose(self, options: Any) -> Episode:
        options = _check_options(options)
        if "episode_id" in options:
            eid = _check_str(options["episode_id"], "options['episode_id']")
            if eid not in self._episode_index:
                return self.manifest.episode(self.split, eid)  # raises a clear error
            return self.episode_list[self._episode_index[eid]]
        if "episode_index" in options:
            i = _check_whole(options["episode_index"], "options['episode_index']")
            if not self.episode_list:
                raise ProtocolError(
                    f"split {self.split!r} has no fixed episodes, so options['episode_index'] "
                    f"has nothing to pick; pass options={{'task': {{...}}}} or none"
                )
            if not 0 <= i < len(self.episode_list):
                raise ProtocolError(
                    f"episode_index={i} is outside 0..{len(self.episode_list) - 1} for split "
                    f"{self.split!r}"
                )
            return self.episode_list[i]
        if "task" in options:
            return self._custom_task(options["task"])
        if self.task_sampling == "episodes":
            return self.episode_list[int(self.np_random.integers(len(self.episode_list)))]
        area_id = self.area_ids[int(self.np_random.integers(len(self.area_ids)))]
        start, goal, distance = self.sampler.sample(self.np_random)
        return Episode(f"{self.split}/{area_id}/task", area_id, start, goal, distance)

    def _custom_task(self, task: Any) -> Episode:
        if not isinstance(task, dict):
            raise ProtocolError(
                f"options['task'] must be a dict with start and goal (and optionally "
                f"{', '.join(TASK_KEYS[2:])}), got {type(task).__name__} {_short(task)}"
            )
        unknown_keys = sorted(str(k) for k in task if k not in TASK_KEYS)
        if unknown_keys:
            raise ProtocolError(
                f"options['task'] has unknown keys {unknown_keys}; known: {', '.join(TASK_KEYS)}"
            )
        for key in ("start", "goal"):
            if key not in task:
                raise ProtocolError(
                    f"options['task'] lacks {key!r}: give start and goal as (row, col) cells, "
                    f"e.g. {{'start': (0, 0), 'goal': (2, 3)}}"
                )
        area_id = _check_str(task.get("area_id", self.area_ids[0]), "options['task']['area_id']")
        areas = self.manifest.areas(self.split)
        if area_id not in areas:
            raise ProtocolError(f"area {area_id!r} is not in split {self.split!r}")
        start = _check_cell(task["start"], "start")
        goal = _check_cell(task["goal"], "goal")
        self.grid.index(*start)
        self.grid.index(*goal)
        distance = Grid.manhattan(start, goal)
        if distance == 0:
            raise ProtocolError(f"task start and goal are the same cell {start}; goal != start")
        window = _check_cell(task.get("window", (0, 0)), "window")
        rows, cols = areas[area_id].cells
        if not (
            0 <= window[0] <= rows - self.grid.rows and 0 <= window[1] <= cols - self.grid.cols
        ):
            raise ProtocolError(
                f"options['task']['window']={window} does not fit: area {area_id} has "
                f"{rows}x{cols} cells and the grid is {self.grid.label()}, so the window's "
                f"top-left cell must be within (0..{rows - self.grid.rows}, "
                f"0..{cols - self.grid.cols})"
            )
        text, ground = task.get("text"), task.get("ground")
        if text is not None:
            text = _check_str(text, "options['task']['text']")
            if len(text) > TEXT_MAX_LENGTH:
                raise ProtocolError(
                    f"options['task']['text'] has {len(text)} characters; at most "
                    f"{TEXT_MAX_LENGTH} fit the goal space"
                )
        if ground is not None:
            ground = _check_str(ground, "options['task']['ground']")
        return Episode(
            _check_str(
                task.get("episode_id", f"{self.split}/{area_id}/custom"),
                "options['task']['episode_id']",
            ),
            area_id,
            start,
            goal,
            distance,
            window=window,
            ground=ground,
            text=text,
        )

    def _make_goal(self, task: Episode) -> Any:
        gr, gc = task.goal[0] + task.window[0], task.goal[1] + task.window[1]
        if self.modality == "aerial":
            return self.store.cells(task.area_id, "goal")[gr, gc]
        if self.modality == "text":
            return task.text if task.text is not None else self.store.text(task.area_id, gr, gc)
        if task.ground is None:
            raise ManifestError(f"episode {task.episode_id} has no ground-level photo")
        return self.store.ground(task.ground, self.patch_shape[:2])

    def _obs(self) -> dict[str, Any]:
        r, c = self._pos
        wr, wc = self._task.window if self._task is not None else (0, 0)
        goal = self._goal_obs
        patch = self._cells[r + wr, c + wc].copy()
        if self.blank_observations:
            patch[...] = 0
            goal = np.zeros_like(goal) if isinstance(goal, np.ndarray) else ""
        return {  # fresh arrays each call: users keep what the env returns
            "patch": patch,
            "goal": goal.copy() if isinstance(goal, np.ndarray) else goal,
            "position": np.array(self._pos, dtype=np.int64),
            "step": self._step,
        }

    def _info(self) -> dict[str, Any]:
        task = self.task
        info: dict[str, Any] = {
            "action_mask": self.grid.action_mask(*self._pos),
            "episode_token": self._token,
            "step": self._step,
            "position": self._pos,
        }
        if self.privileged:
            info["episode_id"] = task.episode_id
            info["area_id"] = task.area_id
            info["goal_position"] = task.goal
            info["distance"] = task.distance
        return info

    def _charset(self) -> str:
        chars = set(string.printable)
        for area in self.manifest.areas(self.split).values():
            for text in area.cell_text or ():
                chars.update(text)
        for episode in self.episode_list:
            chars.update(episode.text or "")
        return "".join(sorted(chars))


#: What ``reset(options=...)`` accepts (at most one of them).
OPTION_KEYS = ("episode_id", "episode_index", "task")
#: Keys of ``options["task"]``.
TASK_KEYS = ("start", "goal", "area_id", "window", "text", "ground", "episode_id")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_options(options: Any) -> dict[str, Any]:
    """``reset``'s options as a dict with at most one known key, or :class:`ProtocolError`."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ProtocolError(
            f"reset options must be a dict such as {{'episode_id': ID}}, {{'episode_index': I}} "
            f"or {{'task': {{...}}}}, got {type(options).__name__} {_short(options)}"
        )
    unknown_keys = sorted(str(k) for k in options if k not in OPTION_KEYS)
    if unknown_keys:
        raise ProtocolError(
            f"reset options have unknown keys {unknown_keys}; known: {', '.join(OPTION_KEYS)}"
        )
    if len(options) > 1:
        raise ProtocolError(
            f"reset options name {len(options)} ways to choose the episode "
            f"({', '.join(sorted(options))}); give one"
        )
    return options


def _check_str(value: Any, what: str) -> str:
    if not isinstance(value, str) or "\x00" in value:
        raise ProtocolError(f"{what} must be a string, got {type(value).__name__} {_short(value)}")
    return value


def _check_whole(value: Any, what: str) -> int:
    """A whole number (``int`` or numpy integer; not a bool, not ``2.0``), as ``int``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ProtocolError(
            f"{what} must be a whole number, got {type(value).__name__} {_short(value)} "
            f"(fractions are not truncated)"
        )
    return int(value)


def _check_cell(value: Any, key: str) -> tuple[int, int]:
    """A ``(row, col)`` pair of whole numbers, or :class:`ProtocolError` naming the task key."""
    what = f"options['task'][{key!r}]"
    if isinstance(value, str | bytes | dict) or not hasattr(value, "__len__") or len(value) != 2:
        raise ProtocolError(f"{what} must be a (row, col) pair, got {_short(value)}")
    row, col = (_check_whole(v, what) for v in value)
    return row, col


def _resolve(manifest: str | os.PathLike[str] | None) -> Manifest:
    """A manifest folder, id or None (the default manifest), as ``--manifest`` resolves it."""
    from agl_bench.data.datasets import resolve_manifest

    return resolve_manifest(None if manifest is None else os.fspath(manifest))


def register() -> None:
    """Register ``agl_bench/AGL-v0`` with gymnasium (done on ``import agl_bench``)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="agl_bench.run.env:AGLEnv")
