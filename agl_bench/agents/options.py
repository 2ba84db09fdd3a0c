"""Training options, checked before anything trains: ``agl-bench train --options JSON``.

Every built-in trainer declares its options as a frozen dataclass of typed fields with defaults
(:class:`TrainOptions`: ``ppo.PPOOptions`` and the others; ``ppo.DEFAULTS`` is the same as a
dict). :meth:`TrainOptions.from_options` merges what the user gave over the defaults through
:func:`checked_options`, which refuses, with the key, the value and the fix:

* a key the trainer does not know (``"learning_rat"``: "did you mean 'learning_rate'?"), where
  ``{**DEFAULTS, **options}`` used to ignore it silently and train with the default;
* a value of another kind than the default's (a string for a number, a float for a count, a
  bool for a number, a list of something else, NaN or infinity);
* a number outside its bound (:data:`BOUNDS`: a batch of 1e9, a learning rate of 1e308, a
  discount above 1), so a run cannot die an hour in, or train on nonsense;
* a ``device`` other than ``cpu``, ``cuda`` or ``cuda:N`` (and ``cuda`` where torch sees no GPU).

Plug-in trainers (``TRAINERS.add``) check their own options; they may call this too.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from agl_bench.core.errors import TrainingError, closest
from agl_bench.core.limits import TRAIN_OPTION_BOUNDS

#: Bounds of numeric options, by name (``agl_bench.core.limits``, with every other bound); names not
#: listed get :data:`DEFAULT_INT_BOUNDS` or :data:`DEFAULT_FLOAT_BOUNDS`.
BOUNDS = TRAIN_OPTION_BOUNDS
DEFAULT_INT_BOUNDS = (0, 100_000_000)
DEFAULT_FLOAT_BOUNDS = (-1e6, 1e6)
#: Options every built-in trainer takes beside its own (``--device``).
COMMON = ("device",)


def check_device(value: Any) -> str:
    """``cpu``, ``cuda`` or ``cuda:N``; ``cuda`` only where torch sees a GPU."""
    text = value if isinstance(value, str) else None
    ok = text is not None and (
        text in ("cpu", "cuda")
        or (text.startswith("cuda:") and text[5:].isdigit() and len(text) <= 9)
    )
    if not ok:
        raise TrainingError(f"device must be 'cpu', 'cuda' or 'cuda:N', got device={value!r}")
    assert text is not None
    if text.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise TrainingError(
                f"device={text!r} was asked for but torch sees no CUDA GPU; drop --device (or "
                f"pass --device cpu) to train on the CPU"
            )
    return text


def _number(agent: str, key: str, value: Any, integer: bool, where: str = "") -> float:
    label = f"{agent} option {key}{where}"
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "a whole number" if integer else "a number"
        raise TrainingError(f"{label} must be {kind}, got {value!r} ({type(value).__name__})")
    if not math.isfinite(value):
        raise TrainingError(f"{label} must be a finite number, got {value!r}")
    if integer and not isinstance(value, int) and not float(value).is_integer():
        raise TrainingError(f"{label} must be a whole number, got {value!r}")
    low, high = BOUNDS.get(key, DEFAULT_INT_BOUNDS if integer else DEFAULT_FLOAT_BOUNDS)
    if not low <= value <= high:
        raise TrainingError(f"{label} must be in {low:g}..{high:g}, got {value!r}")
    return value


def _like(agent: str, key: str, value: Any, default: Any) -> Any:
    """``value`` checked against the kind of ``default`` (None: any number, list or string)."""
    if default is None:
        if value is None or isinstance(value, str):
            return value
        if isinstance(value, list):
            return [_number(agent, key, v, False, f"[{i}]") for i, v in enumerate(value)]
        return _number(agent, key, value, False)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise TrainingError(f"{agent} option {key} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        return int(_number(agent, key, value, True))
    if isinstance(default, float):
        return float(_number(agent, key, value, False))
    if isinstance(default, str):
        if not isinstance(value, str) or not value or len(value) > 4096:
            raise TrainingError(f"{agent} option {key} must be a non-empty string, got {value!r}")
        return value
    if isinstance(default, list):
        if not isinstance(value, list) or not value or len(value) > 1024:
            raise TrainingError(
                f"{agent} option {key} must be a non-empty list like {default!r}, got {value!r}"
            )
        integer = all(isinstance(v, int) and not isinstance(v, bool) for v in default)
        out = [_number(agent, key, v, integer, f"[{i}]") for i, v in enumerate(value)]
        return [int(v) for v in out] if integer else [float(v) for v in out]
    if isinstance(default, dict):
        if not isinstance(value, dict):
            raise TrainingError(f"{agent} option {key} must be a JSON object, got {value!r}")
        return dict(value)
    return value


def checked_options(
    agent: str,
    given: Mapping[str, Any],
    defaults: Mapping[str, Any],
    free: Iterable[str] = (),
) -> dict[str, Any]:
    """``defaults`` updated by ``given``, each given value checked (see the module doc).

    Args:
        agent: The agent's name, for messages.
        given: The user's options (``--options``, ``--device``).
        defaults: The trainer's options and their defaults; a value's kind is its default's.
        free: Further keys the trainer reads and checks itself (GOMAA-Geo's ``stage``).
    """
    if not isinstance(given, Mapping):
        raise TrainingError(
            f"{agent} options must be a JSON object, got {type(given).__name__}: {given!r}"
        )
    known = [*defaults, *COMMON, *free]
    out = dict(defaults)
    for key, value in given.items():
        if not isinstance(key, str) or key not in known:
            hint = closest(str(key), known)
            raise TrainingError(
                f"unknown {agent} option {key!r}.{hint} Its options: {', '.join(sorted(known))}."
            )
        if key == "device":
            out[key] = check_device(value)
        elif key in defaults:
            out[key] = _like(agent, key, value, defaults[key])
        else:
            out[key] = value
    return out


_Options = TypeVar("_Options", bound="TrainOptions")


@dataclasses.dataclass(frozen=True)
class TrainOptions:
    """A trainer's options: subclass it with one typed field per option and its default, e.g.
    ``learning_rate: float = 3e-4``. A value's kind is its default's (a float default takes
    any finite number, an int one a whole number, a list one a list of the same kind of
    number); numbers are bounded by :data:`BOUNDS`. ``device`` (:data:`COMMON`) is taken by
    every trainer and read from :attr:`device`."""

    #: ``cpu``, ``cuda`` or ``cuda:N`` (``--device``).
    device: str = "cpu"

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Each option's default, by name (``device`` left out: it is common to all)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name in COMMON:
                continue
            if f.default is not dataclasses.MISSING:
                out[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                out[f.name] = f.default_factory()
        return out

    @classmethod
    def from_options(
        cls: type[_Options], agent: str, given: Mapping[str, Any], free: Iterable[str] = ()
    ) -> _Options:
        """The options of a run: ``given`` (``--options``, ``--device``) checked by
        :func:`checked_options` and merged over the defaults; keys in ``free`` are accepted
        and left to the trainer (they are no fields)."""
        merged = checked_options(agent, given, cls.defaults(), free)
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in merged.items() if k in names})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: Where each built-in trainer's option defaults live (``module:attribute``).
_DEFAULTS_OF = {
    "ppo": "agl_bench.agents.ppo:DEFAULTS",
    "airloc": "agl_bench.agents.airloc:DEFAULTS",
    "dit": "agl_bench.agents.dit:DEFAULTS",
    "belief": "agl_bench.agents.belief.train:DEFAULTS",
}


def check_train_options(agent: str, options: Mapping[str, Any]) -> None:
    """Refuse bad options of a built-in trainer before its run touches ``--out`` (the trainers
    check again when they merge them); other trainers' options are theirs to check."""
    import importlib

    if agent in _DEFAULTS_OF:
        module, attr = _DEFAULTS_OF[agent].split(":")
        checked_options(agent, options, getattr(importlib.import_module(module), attr))
        return
    from agl_bench.agents.gomaa.agent import VARIANTS

    if agent in VARIANTS:
        from agl_bench.agents.gomaa.train import gomaa_options

        gomaa_options(agent, dict(options))
