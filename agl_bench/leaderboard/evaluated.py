"""The *evaluated* tier: the board's keeper evaluates the agent itself, on episodes it could not
have seen, in a sandbox that cannot read them (``agl-bench submit RESULTS --evaluate``).

A reproduced entry proves only that the submitter's file came from the submitter's code: an
agent that memorised the public test episodes, or regenerates the public synthetic world, is
reproduced as faithfully as an honest one. :func:`evaluate_submission` runs what a challenge
server does:

1. the recorded agent (registry name, package and version, constructor arguments) must be
   installed here; it is built **inside** a sandbox (:mod:`agl_bench.run.isolation`; bwrap or
   unshare, never the plain ``process`` mode, which can read the private files) and the
   checkpoint it loads must have the recorded sha256;
2. the agent checker runs on it, isolated (:func:`agl_bench.run.check.check_agent`); every
   check must pass;
3. **private episodes**: the test split's areas with episodes drawn from a secret seed under the
   track's episode distribution (the manifest's ``k`` per area and C, or per area);
4. **a private world** (synthetic manifests): a fresh test split built with the manifest's own
   builder parameters, a secret world seed and a secret episode seed.

Each private run is an isolated :func:`~agl_bench.run.runner.run_agent` with the recorded budget,
modality and trial count and a fresh salt; its SR and area-bootstrap interval are recorded in the
entry's ``evaluation`` block beside the submitted SR, which is flagged when it lies outside an
evaluated interval. A submitted SR *significantly above* a private run (the difference exceeds
the root sum of squares of the two 95 % half-widths: a one-sided two-sample test at about
97.5 %) is refused: what the submitter measured is not what the agent does on unseen episodes.
The secrets are never written: the entry keeps the sha256 of a random nonce and the secrets,
so a keeper who kept them can show later which episodes were used. The private
world lives in a temporary folder and its embedding-cache entries are removed afterwards.
"""

from __future__ import annotations

import hashlib
import json
import math
import secrets
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from agl_bench._version import __version__
from agl_bench.core.errors import AglError, LeaderboardError
from agl_bench.data.manifest import Manifest, load_manifest

#: The tier's name on the board.
EVALUATED = "evaluated"
#: Bits of each secret seed.
SECRET_BITS = 62


def private_episodes(manifest: Manifest, seed: int, split: str = "test") -> Manifest:
    """``manifest`` with the episodes of ``split`` redrawn from ``seed`` (the same areas, the
    track's episode distribution, the manifest's ``k``); a separate object, nothing written."""
    from agl_bench.data.episodes import (
        BALANCED,
        DEFAULT_K,
        draw_balanced_split,
        draw_track_episodes,
    )

    private = manifest
    k = int(private.doc.get("protocol", {}).get("k", DEFAULT_K))
    windows: dict[str, list[tuple[int, int]]] = {}
    for e in private.episodes(split):
        windows.setdefault(e.area_id, []).append(e.window)
    track, grid, distances = private.track, private.grid, private.distances
    areas = list(private.areas(split))
    if private.design == BALANCED:  # the manifest's own design, from the secret seed
        fresh = draw_balanced_split(track, grid, areas, split, distances, k, seed)
    else:
        fresh = [
            e for a in areas for e in draw_track_episodes(track, grid, a, split, distances, k, seed)
        ]
    # An area's window is where the agent's grid lies in it; any of its episodes' fits (for
    # aerial goals: a text or photo goal fixes the goal's cell, see evaluate_submission).
    drawn, seen = [], dict.fromkeys(areas, 0)
    for e in fresh:
        own = windows.get(e.area_id, [(0, 0)])
        drawn.append(replace(e, window=own[seen[e.area_id] % len(own)]))
        seen[e.area_id] += 1
    return manifest.with_episodes(split, drawn)


def private_world(
    manifest: Manifest, world_seed: int, episode_seed: int, root: Path, progress: bool = False
) -> Manifest | None:
    """A fresh test split from the manifest's synthetic builder with secret seeds (as many test
    areas as the manifest has), built under ``root``; None for a manifest of another builder."""
    from agl_bench.dataset_builders.synthetic import SyntheticBuilder

    builder = manifest.doc.get("builder")
    if not isinstance(builder, dict) or builder.get("name") != "synthetic":
        return None
    params = builder.get("params")
    if not isinstance(params, dict):
        raise LeaderboardError(f"manifest {manifest.id} records no builder parameters")
    fresh = {
        **params,
        "world_seed": world_seed,
        "protocol_seed": episode_seed,
        "n_train": 0,
        "n_val": 0,
        "n_test": len(manifest.areas("test")),
    }
    try:
        path, _ = SyntheticBuilder(**fresh).build(root, progress=progress)
    except TypeError as exc:  # parameters of another agl-bench version
        raise LeaderboardError(
            f"manifest {manifest.id}'s builder parameters do not build here ({exc}); evaluate "
            f"it with the agl-bench version that built it"
        ) from None
    return load_manifest(path)


def _summary(doc: dict[str, Any], manifest: Manifest, what: str) -> dict[str, Any]:
    m = doc["metrics"]
    against = (doc.get("reference") or {}).get("normalized_against") or {}
    out = {
        "what": what,
        "manifest_sha256": manifest.sha256,
        "episodes": len(doc["episodes"]) // max(int(doc["protocol"]["trials"]), 1),
        "trials": int(doc["protocol"]["trials"]),
        "sr": float(m["sr"]),
        "sr_ci_low": float(m["sr_ci_low"]),
        "sr_ci_high": float(m["sr_ci_high"]),
    }
    if isinstance(m.get("normalized"), int | float):
        out["normalized"] = float(m["normalized"])
    if isinstance(against.get("mean"), int | float):
        out["blind"] = float(against["mean"])
    return out


def _significantly_above(metrics: dict[str, Any], runs: list[dict[str, Any]]) -> str:
    """The first private run below which the submitted SR lies significantly (a one-sided
    two-sample test at 97.5 %: the difference exceeds the root sum of squares of the two 95 %
    half-widths), described; "" when none."""
    stated = float(metrics["sr"])
    low, high = metrics.get("sr_ci_low"), metrics.get("sr_ci_high")
    half = (
        (float(high) - float(low)) / 2
        if isinstance(low, int | float) and isinstance(high, int | float)
        else 0.0
    )
    for r in runs:
        theirs = (r["sr_ci_high"] - r["sr_ci_low"]) / 2
        margin = math.hypot(half, theirs)
        if stated - r["sr"] > margin:
            return (
                f"{r['what']}: SR {r['sr']:.4f} [{r['sr_ci_low']:.4f}, {r['sr_ci_high']:.4f}], "
                f"{stated - r['sr']:.4f} below the submitted, more than the margin {margin:.4f}"
            )
    return ""


def _drop_cache(sha256: str) -> None:
    """Remove the embedding-cache entries of a private world (every encoder's)."""
    from agl_bench.data.cache import cache_root

    root = cache_root()
    if root.is_dir():
        for encoder in root.iterdir():
            if (encoder / sha256).is_dir():
                shutil.rmtree(encoder / sha256, ignore_errors=True)


def evaluate_submission(
    doc: dict[str, Any],
    manifest: Manifest,
    where: str = "results file",
    isolate: str = "auto",
    progress: bool = False,
    say: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Steps 1-4 of the module doc; returns the entry's ``evaluation`` block, or raises a
    :class:`~agl_bench.core.errors.LeaderboardError` naming the check that failed."""
    from agl_bench.run.check import check_agent
    from agl_bench.run.isolation import IsolatedAgent, IsolationError, choose
    from agl_bench.run.reproduce import check_checkpoint, check_installed
    from agl_bench.run.runner import run_agent

    note = say or (lambda _: None)
    agent_doc = doc["agent"]
    if agent_doc.get("privileged"):
        raise LeaderboardError(
            f"{where}: a privileged agent reads the goal by design; it has no evaluated tier"
        )
    try:
        name, kwargs = check_installed(agent_doc, where)
        mode = choose(isolate)
    except AglError as exc:
        raise LeaderboardError(f"{exc} (--evaluate cannot evaluate it here)") from None
    if mode not in ("bwrap", "unshare"):
        raise LeaderboardError(
            f"--evaluate needs a sandbox (bwrap or unshare), not {mode!r}: a plain child process "
            f"could read the private episodes from disk"
        )
    protocol = doc["protocol"]
    budget, modality = int(protocol["budget"]), str(protocol["modality"])
    trials, distances = int(protocol["trials"]), [int(c) for c in protocol["distances"]]
    if modality == "ground":
        raise LeaderboardError(
            f"{where}: ground-level goals are photos per episode; private episodes cannot be "
            f"drawn for them yet (evaluate an aerial or text run)"
        )
    if modality != "aerial" and any(e.window != (0, 0) for e in manifest.episodes("test")):
        raise LeaderboardError(
            f"{where}: manifest {manifest.id} places each episode's window around a fixed goal "
            f"location, which a {modality} goal describes; private episodes can be drawn for "
            f"its aerial goals only"
        )
    note(f"checking agent {name!r} in a sandbox ({mode})...")
    try:
        with IsolatedAgent(name, kwargs, mode, manifest) as proxy:
            check_checkpoint(agent_doc, proxy, where)
            report = check_agent(
                proxy,
                manifest,
                split="test",
                budget=budget,
                modality=modality,
                name=name,
            )
    except IsolationError as exc:
        raise LeaderboardError(f"{where}: the agent could not be evaluated: {exc}") from None
    except AglError as exc:
        raise LeaderboardError(f"{exc} (--evaluate cannot evaluate it)") from None
    failed = report.failures()
    if failed:
        first = failed[0]
        raise LeaderboardError(
            f"{where}: agent {name!r} fails the agent checker ({len(failed)} check(s); "
            f"{first.name}: {first.message}); it cannot enter the evaluated tier"
        )
    episode_seed = secrets.randbits(SECRET_BITS)
    world_seed = secrets.randbits(SECRET_BITS)
    world_episode_seed = secrets.randbits(SECRET_BITS)
    nonce = secrets.token_hex(16)
    runs: list[dict[str, Any]] = []

    def run_on(private: Manifest, what: str) -> None:
        note(f"evaluating {name!r} on {what} ({mode})...")
        try:
            out = run_agent(
                name,
                private,
                split="test",
                agent_kwargs=kwargs,
                isolate=mode,
                progress=progress,
                budget=budget,
                modality=modality,
                trials=trials,
                distances=distances,
            )
        except AglError as exc:
            raise LeaderboardError(f"{where}: the evaluation on {what} failed: {exc}") from None
        runs.append(_summary(dict(out), private, what))

    run_on(private_episodes(manifest, episode_seed), "private episodes over the test areas")
    with tempfile.TemporaryDirectory(prefix="agl-private-") as tmp:
        note("building a private world (fresh test areas, secret seeds)...")
        world = private_world(manifest, world_seed, world_episode_seed, Path(tmp), progress)
        if world is not None:
            try:
                run_on(world, "a private world (fresh test areas)")
            finally:
                _drop_cache(world.sha256)
    stated = float(doc["metrics"]["sr"])
    outside = [r["what"] for r in runs if not r["sr_ci_low"] <= stated <= r["sr_ci_high"]]
    above = _significantly_above(doc["metrics"], runs)
    if above:
        every = "; ".join(
            f"{r['what']}: {r['sr']:.4f} [{r['sr_ci_low']:.4f}, {r['sr_ci_high']:.4f}]"
            for r in runs
        )
        raise LeaderboardError(
            f"{where}: the submitted SR {stated:.4f} lies significantly above the keeper's "
            f"evaluation of the same agent ({above}; every private run: {every}); it cannot "
            f"enter the evaluated tier. An honest agent lands here by chance about once in 40 "
            f"private runs (here {len(runs)}): submit again to draw new secrets. If it recurs, "
            f"the submitted records did not come from this agent on unseen episodes (a "
            f"memorised test sample, a look at the data, a forged file)"
        )
    commitment = hashlib.sha256(
        json.dumps([nonce, episode_seed, world_seed, world_episode_seed]).encode()
    ).hexdigest()
    return {
        "checked_by": f"agl-bench {__version__}",
        "when": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "isolation": mode,
        "checks": [r.name for r in report.results if r.status == "pass"],
        "runs": runs,
        "submitted_sr": stated,
        "submitted_outside": outside,
        "secrets_sha256": commitment,
    }
