"""Bounds on every number a user (or a file) can hand agl-bench, and the checks that apply them.

A number past its bound is refused with one line that names it, its value and the allowed
range, before anything is allocated: ``--budget 1000000`` or a resealed manifest with a
100000x100000 grid must not reach ``numpy`` as an allocation of gigabytes. The table in
``docs/protocol.md`` ("Limits") lists the same values; :data:`CLI_BOUNDS` is what the command line
checks, by option name, after parsing.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

from agl_bench.core.errors import AglError

#: Cells per side of the agent's grid (the paper uses 5 and 10; the search track 8).
MAX_GRID = 32
#: Cells per side of one area's own cell grid (MM-GAG areas are larger than the agent's grid).
MAX_AREA_CELLS = 256
#: Pixels per side of one cell.
MAX_CELL_PX = 2048
#: Step budget B (62 is the largest distance on a 32x32 grid).
MAX_BUDGET = 256
#: Trials of one run.
MAX_TRIALS = 100
#: Episodes x trials x (budget + 1) of one run: the step slots the evaluator allocates
#: (about 12 bytes each).
MAX_STEP_SLOTS = 1 << 26
#: Largest seed (numpy seeds are unsigned 32-bit words here).
MAX_SEED = 2**32 - 1
#: Nesting depth of JSON read from manifests and checkpoint configs.
MAX_JSON_DEPTH = 64

#: Command-line bounds by option name (``dest``): ``(low, high)``, inclusive. An option absent
#: from a command, or left at None, is not checked.
CLI_BOUNDS: Mapping[str, tuple[float, float]] = {
    "grid": (2, MAX_GRID),
    "budget": (1, MAX_BUDGET),
    "trials": (1, MAX_TRIALS),
    "trial": (0, MAX_TRIALS - 1),
    "distance": (1, 2 * MAX_GRID - 2),
    "seed": (0, MAX_SEED),
    "protocol_seed": (0, MAX_SEED),
    "split_seed": (0, MAX_SEED),
    "cell_px": (8, MAX_CELL_PX),
    "version": (1, 1_000_000),
    "workers": (1, 64),
    "quality": (1, 100),
    "retries": (0, 100),
    "backoff": (0, 3600),
    "timeout": (0.001, 3600),
    "episodes": (1, 100_000),
    "k": (1, 1000),
    "max_states": (0, 100_000_000),
    "steps": (1, 1_000_000_000),
    "eval_every": (0, 1_000_000_000),
    "batch_size": (1, 65_536),
    "epochs": (1, 100_000),
    "max_areas": (1, 1_000_000),
    "areas_per_batch": (1, 10_000),
    "lr": (1e-12, 10.0),
    "max_nodata": (0.0, 1.0),
    "dpi": (10, 2400),
    "threads": (1, 1024),
}
#: Bounds of the built-in trainers' numeric options (``agl-bench train --options``), by name:
#: ``(low, high)``, inclusive (``agl_bench.agents.options``).
TRAIN_OPTION_BOUNDS: Mapping[str, tuple[float, float]] = {
    "learning_rate": CLI_BOUNDS["lr"],
    "pretrain_lr": CLI_BOUNDS["lr"],
    "gasp_lr": CLI_BOUNDS["lr"],
    "weight_decay": (0.0, 10.0),
    "gamma": (0.0, 1.0),
    "gae_lambda": (0.0, 1.0),
    "clip_range": (1e-6, 10.0),
    "ent_coef": (0.0, 100.0),
    "vf_coef": (0.0, 100.0),
    "dropout": (0.0, 0.99),
    "goal_noise": (0.0, 10.0),
    "selection_temperature": (1e-6, 100.0),
    "return_scale": (1e-6, 1e6),
    "batch": CLI_BOUNDS["batch_size"],
    "batch_size": CLI_BOUNDS["batch_size"],
    "gasp_batch": CLI_BOUNDS["batch_size"],
    "pretrain_batch": CLI_BOUNDS["batch_size"],
    "n_envs": CLI_BOUNDS["batch_size"],
    "episodes_per_update": CLI_BOUNDS["batch_size"],
    "n_steps": (1, 100_000),
    "n_epochs": (1, 10_000),
    "layers": (1, 64),
    "heads": (1, 64),
    "hidden": (1, 16_384),
    "embed": (1, 16_384),
    "beam": (1, 100_000),
    "gasp_steps": (0, 100_000_000),
    "pretrain_steps": (0, 100_000_000),
    "gasp_eval_every": (0, 100_000_000),
    "temperatures": (1e-6, 100.0),
    "target_returns": (-1e6, 1e6),
}
#: Options holding a list of numbers in text (``4-8``, ``0,2,4``, ``300,50,50``): every number in
#: them is bounded.
CLI_LIST_BOUNDS: Mapping[str, tuple[int, int]] = {
    "distances": (1, 2 * MAX_GRID - 2),
    "offsets": (0, MAX_BUDGET),
    "areas": (0, 1_000_000),
}


class LimitError(AglError, ValueError):
    """A number outside its documented bound."""


def check_range(name: str, value: Any, low: float, high: float, fix: str = "") -> None:
    """Raise :class:`LimitError` unless ``low <= value <= high`` (and finite)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise LimitError(f"{name} must be a number, got {name}={value!r}")
    if not math.isfinite(value) or not low <= value <= high:
        tail = f"; {fix}" if fix else ""
        raise LimitError(
            f"{name}={value!r} is outside the allowed {_num(low)}..{_num(high)} (limits: "
            f"docs/protocol.md){tail}"
        )


def check_cli_args(args: Any) -> None:
    """Check every bounded option of a parsed command line (see :data:`CLI_BOUNDS`)."""
    values = vars(args)
    for dest, (low, high) in CLI_BOUNDS.items():
        value = values.get(dest)
        if isinstance(value, int | float) and not isinstance(value, bool):
            check_range(f"--{dest.replace('_', '-')}", value, low, high)
    for dest, (low, high) in CLI_LIST_BOUNDS.items():
        value = values.get(dest)
        if isinstance(value, str):
            for token in re.findall(r"\d+", value):
                if len(token) > 12 or not low <= int(token) <= high:
                    raise LimitError(
                        f"--{dest} {value!r} holds {token[:16]}, outside the allowed "
                        f"{low}..{high} (limits: docs/protocol.md)"
                    )


def json_depth(obj: Any, limit: int = MAX_JSON_DEPTH) -> int:
    """Nesting depth of a parsed JSON value, without recursion (stops counting past ``limit``)."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(obj, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, dict | list):
            deepest = max(deepest, depth)
            if depth > limit:
                return depth
            items = value.values() if isinstance(value, dict) else value
            stack.extend((v, depth + 1) for v in items if isinstance(v, dict | list))
    return deepest


def _num(value: float) -> str:
    return f"{int(value):,}" if float(value).is_integer() else f"{value:g}"
