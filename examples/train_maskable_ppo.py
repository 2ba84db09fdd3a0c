"""Train your own agent and put it on a board: MaskablePPO from scratch, on cached embeddings.

The whole path of an RL user, with public APIs only:

1. a training env: ``gymnasium.make("agl_bench/AGL-v0", split="train")`` wrapped in
   ``EmbeddingObservation`` (the encoder's cached vectors instead of pixels); the env has
   ``action_masks()``, so sb3-contrib's ``MaskablePPO`` masks invalid moves with no wrapper;
2. ``MaskablePPO(...).learn(...)``, then ``model.save``;
3. ``agl_bench.evaluate(SB3Agent(path=...))``: the batched evaluator feeds the policy the same
   cached vectors the wrapper gave it in training;
4. ``agl_bench.register_manifest`` + ``agl_bench.submit(..., reproduce=True)`` on a fresh board
   (the entry is re-run and enters the reproduced tier);
5. ``agl_bench.plot`` beside the Random agent and the exact references.

By default it builds a small synthetic world (12 / 4 / 6 areas, 5 x 5) so that it runs in
about a minute on two CPU cores; pass ``--manifest synthetic-5x5-v3 --steps 200000`` for a real
run. A few thousand steps do not make a good agent: the point is the path, not the score.

    python examples/train_maskable_ppo.py --out example-run
    python examples/train_maskable_ppo.py --out ppo-run --manifest synthetic-5x5-v3 --steps 200000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

#: The small world's manifest version: one the released worlds do not use, so a fresh board can
#: register it beside the packaged synthetic-5x5-v3.
EXAMPLE_VERSION = 100


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="folder for the model, results, board, plot")
    parser.add_argument(
        "--manifest",
        metavar="PATH|ID",
        help="manifest to train (train split) and evaluate (test split) on (default: build a "
        "small 5x5 world into OUT/manifests)",
    )
    parser.add_argument("--steps", type=int, default=4096, help="environment steps (4096)")
    parser.add_argument("--envs", type=int, default=8, help="environments stepped together (8)")
    parser.add_argument("--encoder", default="default", help="encoder spec (default)")
    parser.add_argument("--seed", type=int, default=0, help="seed (0)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    args = parser.parse_args(argv)

    import gymnasium as gym
    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.env_util import make_vec_env

    import agl_bench
    from agl_bench.run.wrappers import EmbeddingObservation

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    if args.manifest is None:  # a small world of its own, built in seconds
        from agl_bench.dataset_builders.synthetic import SyntheticBuilder

        builder = SyntheticBuilder(grid=5, n_train=12, n_val=4, n_test=6, version=EXAMPLE_VERSION)
        manifest, _ = builder.build(out / "manifests", progress=False)
    else:
        manifest = args.manifest

    def training_env() -> gym.Env:
        env = gym.make(agl_bench.ENV_ID, manifest=manifest, split="train")
        return EmbeddingObservation(env, args.encoder)

    venv = make_vec_env(training_env, n_envs=args.envs, seed=args.seed)
    model = MaskablePPO(
        "MultiInputPolicy",
        venv,
        n_steps=max(1, 1024 // args.envs),
        batch_size=256,
        n_epochs=4,
        learning_rate=3e-4,
        seed=args.seed,
        verbose=0,
    )
    model.learn(total_timesteps=args.steps)
    model_path = (out / "model.zip").resolve()
    model.save(model_path)
    print(f"trained MaskablePPO for {model.num_timesteps} steps -> {model_path}")

    agent = agl_bench.SB3Agent(path=model_path, encoder=args.encoder, name="my-maskable-ppo")
    results = agl_bench.evaluate(agent, manifest=manifest, split="test")
    results.write(out / "results.json", force=True)
    random = agl_bench.evaluate("random", manifest=manifest, split="test")
    random.write(out / "random.json", force=True)
    print(results.table())

    board = out / "leaderboard.json"
    board.unlink(missing_ok=True)  # a fresh board each run
    agl_bench.register_manifest(manifest, board)
    outcome = agl_bench.submit(results, board, reproduce=True)
    entry = outcome.entry
    print(
        f"submitted {entry['name']!r} to {board}: SR {entry['sr']:.4f}, tier {entry['tier']}, "
        f"rank {outcome.rank} of {outcome.of}"
    )

    figure = agl_bench.plot([results, random], out / "sr.png")
    print(f"wrote {figure}  ({time.perf_counter() - t0:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
