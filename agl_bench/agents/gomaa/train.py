"""``agl-bench train --agent gomaa``: GASP pretraining, then the planner, into one folder.

Stages (``--options '{"stage": ...}'``):

* ``all`` (default): GASP into ``OUT/gasp`` (``gasp_steps`` gradient steps), then the planner
  into ``OUT`` (``--steps`` environment steps). ``OUT`` is the checkpoint agents load.
* ``gasp``: only GASP, into ``OUT/gasp`` (``llm-geo`` runs it: ``--checkpoint OUT/gasp``).
* ``planner``: only the planner, on the GASP of ``OUT/gasp`` or of ``gasp_from`` (any folder
  holding GASP weights: a GASP-stage or full checkpoint of the same encoder).

Variants: ``gomaa-goalblind`` pretrains its own GASP with the goal token masked;
``gomaa-sparse`` and ``gomaa-nohistory`` differ from ``gomaa`` only in the planner stage, so
they can reuse a GASP with ``"gasp_from"`` (the same seed and settings train the same GASP
anyway); ``llm-geo`` is the GASP stage alone, written to ``OUT`` itself. ``mask-gomaa`` trains
nothing: it runs ``gomaa``'s checkpoint with the goal hidden.

Other options: ``backbone`` (a transformers ``model_type``, default ``gpt2``),
``backbone_config`` (sizes), ``pretrained`` (a name or folder of pretrained backbone weights),
``device`` (``cpu`` or ``cuda``), and the GASP, planner and backbone settings of
:class:`.options.GomaaOptions`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from agl_bench.agents.gomaa.options import EPISODE_LENGTHS, GASP_WALKS, STAGES
from agl_bench.core.errors import TrainingError


def gomaa_options(agent: str, given: dict[str, Any]) -> dict[str, Any]:
    """``given`` checked against every option a GOMAA-Geo agent takes (the GASP and planner
    settings, the backbone, the stage: :class:`~.options.GomaaOptions`): a misspelt key or a
    value of the wrong kind is an error before anything trains. Returns only what was given (the
    stages fill in their defaults)."""
    from agl_bench.agents.gomaa.options import FREE, GomaaOptions
    from agl_bench.agents.options import checked_options

    defaults, free = GomaaOptions.checked_defaults(), FREE
    checked = checked_options(agent, given, defaults, free)
    for key in ("gasp_from", "pretrained"):
        value = given.get(key)
        if value is not None and (not isinstance(value, str) or not value):
            raise TrainingError(f"{agent} option {key} must be a folder or name, got {value!r}")
    for key, choices in (("gasp_walks", GASP_WALKS), ("episode_lengths", EPISODE_LENGTHS)):
        if checked[key] not in choices:
            raise TrainingError(f"{key} must be one of {', '.join(choices)}, got {checked[key]!r}")
    return {k: checked[k] for k in given}


def train(job: Any) -> dict[str, Any]:
    """Run the stages asked for; returns the last stage's training record."""
    from agl_bench.agents.checkpoint import check_encoder, load_weights
    from agl_bench.agents.gomaa.agent import VARIANTS
    from agl_bench.agents.gomaa.gasp import gasp_settings, pretrain
    from agl_bench.agents.gomaa.options import GomaaOptions
    from agl_bench.agents.gomaa.planner import train_planner
    from agl_bench.agents.training import make_encoder_for

    if job.agent not in VARIANTS:
        raise TrainingError(f"{job.agent!r} is not a GOMAA-Geo agent ({', '.join(VARIANTS)})")
    variant = VARIANTS[job.agent]
    opts = gomaa_options(job.agent, dict(job.options))
    stage = opts.pop("stage", "all")
    if stage not in STAGES:
        raise TrainingError(f"stage must be one of {', '.join(STAGES)}, got stage={stage!r}")
    if not variant["planner"] and stage == "planner":
        raise TrainingError("llm-geo has no planner; train it with the gasp stage")
    device = str(opts.pop("device", "cpu"))
    gasp_from = opts.pop("gasp_from", None)
    job = dataclasses.replace(job, options=opts)
    encoder = make_encoder_for(job)

    out = Path(job.out)
    gasp_dir = Path(gasp_from) if gasp_from else (out if not variant["planner"] else out / "gasp")
    record: dict[str, Any] = {}
    if stage in ("all", "gasp") and not gasp_from:
        gasp_steps = int(opts.get("gasp_steps", GomaaOptions.gasp_steps))
        gasp_job = dataclasses.replace(job, out=gasp_dir, steps=gasp_steps)
        gasp_dir.mkdir(parents=True, exist_ok=True)
        record = pretrain(gasp_job, encoder, gasp_settings(opts, variant["mask_goal"]), device)
    if not variant["planner"] or stage == "gasp":
        return record
    if not (gasp_dir / "model.safetensors").is_file():
        raise TrainingError(
            f"no GASP weights in {gasp_dir}; run the GASP stage first with `agl-bench train "
            f'--agent {job.agent} --out {out} --options \'{{"stage": "gasp"}}\'` or pass '
            f'\'{{"gasp_from": "DIR"}}\''
        )
    gasp_config, state = load_weights(gasp_dir)
    check_encoder(gasp_config, encoder, str(gasp_dir))
    if bool(gasp_config.model["gasp"].get("mask_goal")) != bool(variant["mask_goal"]):
        raise TrainingError(
            f"the GASP in {gasp_dir} has mask_goal={gasp_config.model['gasp'].get('mask_goal')}, "
            f"but {job.agent} needs mask_goal={variant['mask_goal']}; pretrain a matching GASP"
        )
    gasp_state = {k: v for k, v in state.items() if k.startswith("gasp.")}
    only = dataclasses.replace(gasp_config, model={**gasp_config.model, "stage": "gasp"})
    return train_planner(job, encoder, only, gasp_state, device)
