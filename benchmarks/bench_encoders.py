"""Encoder throughput and cached-versus-cold evaluation, measured side by side in one run.

Measures, on one synthetic manifest:

* ``patches/s`` of each encoder on CPU (aerial patches, batched), and ``texts/s``;
* an evaluation of an embedding-reading agent over every fixed episode of the split, **cold**
  (the agent encodes each observed patch and each goal as it goes, as a feature extractor with
  no cache does) against **cached** (the same agent reading vectors from the on-disk cache,
  filled beforehand by ``agl-bench embed``), both through the batched evaluator.

Encoders: ``default`` (the embedded encoder) and, when open_clip is installed, a randomly
initialised open_clip ``ViT-B-32`` (the architecture of a real CLIP; weights do not change speed).

Usage::

    python benchmarks/bench_encoders.py                       # Markdown table
    python benchmarks/bench_encoders.py --skip-clip --areas 10
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.agent_api.base import Agent
from agl_bench.data.areas import AreaStore
from agl_bench.data.cache import EmbeddingCache, SplitEmbeddings
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.encoders.base import Encoder, make_encoder
from agl_bench.run.evaluate import evaluate


class GreedyEmbeddingAgent(Agent):
    """Moves among valid actions, preferring to continue while the patch grows more similar to
    the goal; a stand-in for any policy over (patch, goal) embeddings."""

    name = "bench-embedding"
    stochastic = False

    def __init__(self, features: Any) -> None:
        self.features = features  # cold: an Encoder; cached: an EmbeddingCache

    def reset_batch(self, batch: Any, seed: int) -> None:
        self.rng = batch.rng
        self.goal = self._goals(batch)
        self.last = np.full(batch.n, -np.inf)

    def _goals(self, batch: Any) -> np.ndarray:
        if isinstance(self.features, EmbeddingCache):
            return np.asarray(batch.goal_vectors(self.features))
        goals = batch.goals()
        return self.features.encode(goals, batch.modality)

    def _patches(self, batch: Any) -> np.ndarray:
        if isinstance(self.features, EmbeddingCache):
            return np.asarray(batch.patch_vectors(self.features))
        return self.features.encode_aerial(batch.patches())

    def act_batch(self, batch: Any) -> np.ndarray:
        sim = (self._patches(batch) * self.goal).sum(1)
        keep = sim >= self.last
        self.last = sim
        mask = np.asarray(batch.action_mask)
        scores = self.rng.random(4) + mask * 2.0
        prev = np.asarray(batch.last_actions)
        has_prev = prev >= 0
        scores[np.arange(batch.n)[keep & has_prev], prev[keep & has_prev]] += 1.0
        scores[~mask] = -1.0
        return scores.argmax(1)


def patches_per_s(encoder: Encoder, patches: np.ndarray, rounds: int = 3) -> float:
    encoder.encode_aerial(patches[:8])  # warm-up
    best = 0.0
    for _ in range(rounds):
        t0 = time.perf_counter()
        encoder.encode_aerial(patches)
        best = max(best, len(patches) / (time.perf_counter() - t0))
    return best


def texts_per_s(encoder: Encoder, texts: list[str]) -> float:
    encoder.encode_text(texts[:8])
    t0 = time.perf_counter()
    encoder.encode_text(texts)
    return len(texts) / (time.perf_counter() - t0)


def run_eval(agent: Agent, manifest: Manifest, modality: str) -> float:
    t0 = time.perf_counter()
    evaluate(agent, manifest, split="test", modality=modality, trials=1, mode="batched")
    return time.perf_counter() - t0


def retrieval(encoder: Encoder, manifest: Manifest, split: str = "test") -> None:
    """Top-1 of goal -> cell retrieval among the 25 cells of the goal's own area."""
    from agl_bench.encoders.train import paraphrase, partial_description, within_area_top1

    store = AreaStore(manifest)
    areas = manifest.areas(split)
    cells = np.stack([store.cells(a).reshape(-1, *store.cells(a).shape[2:]) for a in areas])
    keys = encoder.encode_aerial(cells.reshape(-1, *cells.shape[2:])).reshape(
        len(areas), -1, encoder.dim
    )
    texts = [t for a in areas.values() for t in (a.cell_text or ())]
    rng = np.random.default_rng(0)
    queries = {
        "text: the world's description": texts,
        "text: partial description": [partial_description(t, rng) for t in texts],
        "text: paraphrase (synonyms)": [paraphrase(t) for t in texts],
    }
    print(f"\n{len(areas)} {split} areas, chance = 1/{keys.shape[1]} = {1 / keys.shape[1]:.3f}\n")
    print("| query | top-1 within the area |")
    print("|---|---|")
    for name, qs in queries.items():
        q = encoder.encode_text(qs).reshape(keys.shape)
        print(f"| {name} | {within_area_top1(q, keys):.3f} |")
    # An aerial goal patch is the observed patch on this world, so patch -> patch retrieval is
    # trivially 1.0 and measures nothing; the cross-modal direction does: each aerial patch
    # retrieves its own cell's text among the area's 25 texts.
    text_keys = encoder.encode_text(texts).reshape(keys.shape)
    print(f"| aerial patch -> its cell's text | {within_area_top1(keys, text_keys):.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--areas", type=int, default=10, help="test areas (default 10)")
    ap.add_argument("--skip-clip", action="store_true", help="only the default encoder")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--retrieval", metavar="MANIFEST", help="only measure retrieval on MANIFEST")
    args = ap.parse_args()
    if args.retrieval:
        from agl_bench.data.datasets import resolve_manifest

        retrieval(make_encoder("default", device="cpu"), resolve_manifest(args.retrieval))
        return
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="agl-bench-enc-"))
    path, _ = SyntheticBuilder(n_train=1, n_val=1, n_test=args.areas).build(tmp, progress=False)
    manifest = load_manifest(path)
    store = AreaStore(manifest)
    patches = np.concatenate(
        [store.cells(a).reshape(-1, 64, 64, 3) for a in manifest.areas("test")]
    )[:512]
    texts = [t for a in manifest.areas("test").values() for t in (a.cell_text or ())][:256]
    encoders: list[tuple[str, Encoder]] = [("default", make_encoder("default", device="cpu"))]
    if not args.skip_clip:
        try:
            encoders.append(
                (
                    "open_clip ViT-B-32 (random init)",
                    make_encoder("openclip:ViT-B-32", device="cpu", batch_size=64),
                )
            )
        except Exception as exc:  # open_clip missing: report and go on
            print(f"(skipping open_clip: {exc})")
    print(
        f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {args.areas} test areas, "
        f"{len(manifest.episodes('test'))} episodes\n"
    )
    print("| encoder | aerial patches/s | texts/s |")
    print("|---|---|---|")
    for name, enc in encoders:
        n = patches if "default" in name else patches[:128]
        print(f"| {name} | {patches_per_s(enc, n):.0f} | {texts_per_s(enc, texts[:64]):.0f} |")
    print(
        "\n| encoder | goals | cold eval (s) | embed once (s) | cached eval (s) | cold / cached |"
    )
    print("|---|---|---|---|---|---|")
    for name, enc in encoders[:1]:
        for modality in ("aerial", "text"):
            cold = run_eval(GreedyEmbeddingAgent(enc), manifest, modality)
            cache = EmbeddingCache(enc, tmp / "cache")
            t0 = time.perf_counter()
            SplitEmbeddings(cache, manifest, "test", modality)
            fill = time.perf_counter() - t0
            cached = run_eval(
                GreedyEmbeddingAgent(EmbeddingCache(enc, tmp / "cache")), manifest, modality
            )
            print(
                f"| {name} | {modality} | {cold:.2f} | {fill:.2f} | {cached:.3f} | "
                f"{cold / cached:.0f}x |"
            )


if __name__ == "__main__":
    main()
