"""InfoNCE training of the encoders' learned towers.

* :func:`train_default`: the embedded default encoder (CNN image tower + projection over frozen
  all-MiniLM-L6-v2) on (cell patch, cell text) pairs of a synthetic train split; on a manifest
  without cell texts (Masa, xBD), ``target="aerial"``: the image tower alone, on (observed cell,
  goal cell) pairs of the same cell, each view photometrically augmented on its own (Masa: the
  same patch twice; xBD: post- against pre-disaster).
* :func:`train_satellite`: a satellite tower with the architecture of a CLIP image tower,
  initialised from it, trained so that aerial patches land on the frozen CLIP embedding of their
  co-located ground photo (the paper's CLIP-MMFE objective), or of their cell text where a
  dataset has text but no photos.

Both use the symmetric InfoNCE loss of CLIP: cross-entropy over the in-batch similarity matrix,
rows and columns, with a learned temperature.
"""

from __future__ import annotations

import copy
import json
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agl_bench.core.errors import EncoderError
from agl_bench.data.areas import AreaStore
from agl_bench.data.episodes import stream
from agl_bench.data.manifest import Manifest
from agl_bench.encoders._torch import pick_device, require
from agl_bench.worlds._text import describe_cell

torch = require("torch")
F = torch.nn.functional


def info_nce(a: Any, b: Any, logit_scale: Any) -> Any:
    """Symmetric InfoNCE between row-aligned batches ``a`` and ``b`` (normalised here)."""
    a = F.normalize(a.float(), dim=-1)
    b = F.normalize(b.float(), dim=-1)
    logits = logit_scale.exp().clamp(max=100.0) * a @ b.T
    labels = torch.arange(len(a), device=a.device)
    return (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels)) / 2


# -- text variants -------------------------------------------------------------------------------
_SPLIT = re.compile(r"(?:\.\s+|;\s+|,\s+|\s+and\s+)")


def clauses(text: str) -> list[str]:
    """A description cut at sentence ends, semicolons, commas and "and"."""
    parts = [p.strip(" .") for p in _SPLIT.split(text.strip())]
    return [p for p in parts if p]


def partial_description(text: str, rng: np.random.Generator) -> str:
    """A random non-empty subset of the clauses of ``text``, in order (a partial description)."""
    parts = clauses(text)
    if len(parts) <= 1:
        return text
    k = int(rng.integers(1, len(parts)))
    keep = sorted(rng.choice(len(parts), size=k, replace=False).tolist())
    out = ", ".join(parts[i] for i in keep)
    return out[:1].upper() + out[1:] + "."


#: Synonyms of the held-out paraphrase queries (never used in training).
PARAPHRASE_SWAPS = {
    "woodland": "trees",
    "forest": "trees",
    "pond": "pool",
    "church": "chapel",
    "river": "stream",
    "fields": "farmland",
    "houses": "homes",
    "main road": "highway",
}


def paraphrase(text: str) -> str:
    """A held-out rewording the world generator never writes and training never sees: synonyms
    and one lower-case clause list. Used to measure retrieval of free text."""
    for a, b in PARAPHRASE_SWAPS.items():
        text = text.replace(a, b)
    return "Seen from above: " + ", ".join(clauses(text)).lower()


def text_variants(
    area_meta: dict[str, Any], texts: Sequence[str], seed: int, rephrasings: int, partials: int
) -> list[list[str]]:
    """Per cell: the stored text, re-phrasings from the cell semantics, and partial descriptions."""
    cells_sem = area_meta.get("cells")
    out: list[list[str]] = []
    for k, text in enumerate(texts):
        variants = [text]
        if cells_sem is not None:
            for j in range(rephrasings):
                variants.append(describe_cell(cells_sem[k], stream(seed, "rephrase", k, j)))
        rng = stream(seed, "partial", k)
        for j in range(partials):
            variants.append(partial_description(variants[j % len(variants)], rng))
        out.append(list(dict.fromkeys(variants)))
    return out


@dataclass(frozen=True)
class CellPairs:
    """Cells and their texts of one split, area by area."""

    area_ids: list[str]
    cells: np.ndarray  # (n_areas, rows*cols, h, w, 3) uint8
    texts: list[list[list[str]]]  # [area][cell] -> variants (first: the stored text)


def cell_pairs(
    manifest: Manifest,
    split: str,
    rephrasings: int = 0,
    partials: int = 0,
    progress: bool = False,
    max_areas: int | None = None,
) -> CellPairs:
    """(cell patch, cell text) pairs of a split, with optional text variants for training."""
    if "text" not in manifest.modalities:
        raise EncoderError(
            f"manifest {manifest.id} has no cell texts (modalities: "
            f"{', '.join(manifest.modalities)}); train on a manifest with text, e.g. the "
            f"synthetic world (`agl-bench build synthetic`)"
        )
    store = AreaStore(manifest, cache_size=4)
    areas = dict(list(manifest.areas(split).items())[:max_areas])
    ids, cells, texts = [], [], []
    for area_id, area in tqdm(areas.items(), desc=f"read {split}", disable=not progress):
        c = store.cells(area_id)
        cells.append(c.reshape(-1, *c.shape[2:]))
        stored = list(area.cell_text or ())
        seed = int(area.meta.get("seed", 0))
        texts.append(text_variants(area.meta, stored, seed, rephrasings, partials))
        ids.append(area_id)
    return CellPairs(ids, np.stack(cells), texts)


#: What the default encoder's image tower is trained to match: cell texts, or the goal view of
#: the same cell (``aerial``; for manifests without texts).
TARGETS = ("text", "aerial")


def default_target(manifest: Manifest) -> str:
    """``text`` when the manifest has cell texts, else ``aerial``."""
    return "text" if "text" in manifest.modalities else "aerial"


@dataclass(frozen=True)
class ViewPairs:
    """Observed and goal views of the same cells of one split, area by area."""

    area_ids: list[str]
    observe: np.ndarray  # (n_areas, n_cells, h, w, 3) uint8
    goal: np.ndarray  # the same cells as goals are cut (xBD: pre-disaster; else the same)


def view_pairs(
    manifest: Manifest, split: str, progress: bool = False, max_areas: int | None = None
) -> ViewPairs:
    """(observed cell, goal cell) pairs of a split; areas must share one cell size."""
    store = AreaStore(manifest, cache_size=4)
    areas = list(manifest.areas(split))[:max_areas]
    if not areas:
        raise EncoderError(f"manifest {manifest.id} has no {split!r} areas to train on")
    obs, goal = [], []
    for area_id in tqdm(areas, desc=f"read {split}", disable=not progress):
        o, g = store.cells(area_id), store.cells(area_id, "goal")
        obs.append(o.reshape(-1, *o.shape[2:]))
        goal.append(g.reshape(-1, *g.shape[2:]))
    shapes = {a.shape for a in obs}
    if len(shapes) != 1:
        raise EncoderError(
            f"the {split} areas of {manifest.id} have cells of several sizes ({sorted(shapes)}); "
            f"train on a manifest built with one --grid and --cell-px"
        )
    return ViewPairs(areas, np.stack(obs), np.stack(goal))


def _photometric(x: Any, generator: Any = None) -> Any:
    """The default encoder's augmentation: a gain, a colour bias and pixel noise per image."""
    n, dev = len(x), x.device
    gain = torch.rand(n, 1, 1, 1, generator=generator, device=dev) * 0.3 + 0.85
    bias = torch.rand(n, 3, 1, 1, generator=generator, device=dev) * 0.3 - 0.15
    noise = torch.randn(x.shape, generator=generator, device=dev)
    return x * gain + bias + 0.05 * noise


# -- retrieval metrics ---------------------------------------------------------------------------
def within_area_top1(query: np.ndarray, keys: np.ndarray) -> float:
    """Top-1 rate of ``(n_areas, n_cells, d)`` queries retrieving their own cell among the keys
    of the same area (chance: 1 / n_cells)."""
    sims = np.einsum("aqd,akd->aqk", query, keys)
    hits = sims.argmax(-1) == np.arange(query.shape[1])[None, :]
    return float(hits.mean())


# -- the default encoder -------------------------------------------------------------------------
def train_default(
    manifest: Manifest,
    out: str | Path,
    epochs: int = 8,
    areas_per_batch: int = 10,
    lr: float = 2e-3,
    seed: int = 0,
    rephrasings: int = 1,
    partials: int = 1,
    max_areas: int | None = 120,
    device: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    target: str | None = None,
) -> dict[str, Any]:
    """Train the default encoder on ``manifest``'s train split and write safetensors to ``out``.

    ``target`` (default: :func:`default_target`): ``text``, the image tower and the text
    projection on (cell, cell text) pairs, kept at the best text-to-cell top-1 on val; or
    ``aerial``, the image tower alone on (observed cell, goal cell) pairs, kept at the best
    goal-to-cell top-1 on val (goals augmented with a fixed seed, so that identical views are
    not trivially matched); its text projection stays untrained and the encoder refuses text.
    Returns the training summary written into the file's metadata.
    """
    target = default_target(manifest) if target is None else target
    if target not in TARGETS:
        raise EncoderError(f"target must be one of {TARGETS}, got target={target!r}")
    if target == "aerial":
        return _train_default_aerial(
            manifest, Path(out), epochs, areas_per_batch, lr, seed, max_areas, device, progress
        )
    from agl_bench.encoders._torch import images_to_tensor
    from agl_bench.encoders.default import (
        DEFAULT_ARCH,
        MEAN,
        STD,
        DefaultModel,
        SentenceEncoder,
        text_model_sha256,
    )

    require("safetensors.torch")  # missing: say so before training, not after
    if epochs < 1 or areas_per_batch < 2:
        raise EncoderError(
            f"need epochs >= 1 and areas_per_batch >= 2, got epochs={epochs}, "
            f"areas_per_batch={areas_per_batch}"
        )
    dev = pick_device(device)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    train = cell_pairs(manifest, "train", rephrasings, partials, progress, max_areas)
    val_split = "val" if "val" in manifest.splits else "test"
    val = cell_pairs(manifest, val_split, 0, 0, progress)
    sentence = SentenceEncoder(dev, DEFAULT_ARCH["text_max_tokens"])
    flat = sorted({t for area in train.texts for cell in area for t in cell})
    where = {t: i for i, t in enumerate(flat)}
    log(f"encoding {len(flat)} distinct training texts with all-MiniLM-L6-v2 ...")
    text_emb = sentence(flat)
    variants = [[[where[t] for t in cell] for cell in area] for area in train.texts]
    val_text = sentence([cell[0] for area in val.texts for cell in area])
    n_areas, n_cells = train.cells.shape[:2]
    size = DEFAULT_ARCH["image_size"]

    model = DefaultModel(DEFAULT_ARCH).to(dev)

    def evaluate_val() -> float:
        model.eval()
        with torch.inference_mode():
            keys = []
            for area in val.cells:
                x = images_to_tensor(area, (size, size), MEAN, STD, dev, torch.float32)
                keys.append(F.normalize(model.aerial(x), dim=-1))
            k = torch.stack(keys).cpu().numpy()
            q = F.normalize(model.text(val_text), dim=-1).cpu().numpy().reshape(k.shape)
        model.train()
        return within_area_top1(q, k)

    def batch_loss(pick: np.ndarray) -> Any:
        imgs = train.cells[pick].reshape(-1, *train.cells.shape[2:])
        x = images_to_tensor(imgs, (size, size), MEAN, STD, dev, torch.float32)
        gain = torch.empty(len(x), 1, 1, 1, device=dev).uniform_(0.85, 1.15)
        bias = torch.empty(len(x), 3, 1, 1, device=dev).uniform_(-0.15, 0.15)
        x = x * gain + bias + 0.05 * torch.randn_like(x)
        idx = [
            variants[a][c][int(rng.integers(len(variants[a][c])))]
            for a in pick
            for c in range(n_cells)
        ]
        t = text_emb[torch.as_tensor(idx, device=dev)]
        return info_nce(model.aerial(x), model.text(t), model.logit_scale)

    best, best_state, history = _fit(
        model,
        list(model.parameters()),
        lr,
        epochs,
        max(1, n_areas // areas_per_batch),
        n_areas,
        areas_per_batch,
        rng,
        batch_loss,
        evaluate_val,
        "train default encoder",
        progress,
    )
    summary = {
        "manifest_id": manifest.id,
        "manifest_sha256": manifest.sha256,
        "text_model_sha256": text_model_sha256(),
        "epochs": epochs,
        "areas_per_batch": areas_per_batch,
        "lr": lr,
        "seed": seed,
        "rephrasings": rephrasings,
        "partials": partials,
        "max_areas": max_areas,
        "train_pairs": int(n_areas * n_cells),
        "train_texts": len(flat),
        "best_val_top1": best,
        "val_split": val_split,
        "seconds": round(time.perf_counter() - t0, 1),
        "history": history,
        "command": f"agl-bench train-encoder default --manifest {manifest.id} --epochs {epochs} "
        f"--seed {seed} --max-areas {max_areas} --out OUT",
    }
    _save_default(Path(out), best_state, summary)
    return summary


def _fit(
    model: Any,
    params: list[Any],
    lr: float,
    epochs: int,
    steps_per_epoch: int,
    n_areas: int,
    areas_per_batch: int,
    rng: np.random.Generator,
    batch_loss: Callable[[np.ndarray], Any],
    evaluate_val: Callable[[], float],
    desc: str,
    progress: bool,
) -> tuple[float, dict[str, Any], list[dict[str, Any]]]:
    """The default encoder's training loop, both targets: AdamW with a one-cycle schedule,
    ``steps_per_epoch`` batches of ``areas_per_batch`` areas in a fresh order each epoch
    (``batch_loss`` of the picked areas), val after each epoch, the best weights kept.
    Returns ``(best val top-1, best state, history)``."""
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=0.05)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=lr, total_steps=epochs * steps_per_epoch, pct_start=0.1
    )
    best, history = -1.0, []
    best_state: dict[str, Any] = {}
    bar = tqdm(range(epochs), desc=desc, disable=not progress)
    for epoch in bar:
        order = rng.permutation(n_areas)
        losses = []
        for s in range(steps_per_epoch):
            loss = batch_loss(order[s * areas_per_batch : (s + 1) * areas_per_batch])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
        top1 = evaluate_val()
        history.append({"epoch": epoch + 1, "loss": float(np.mean(losses)), "val_top1": top1})
        bar.set_postfix(loss=f"{np.mean(losses):.3f}", val_top1=f"{top1:.3f}")
        if not best_state or top1 > best:
            best = top1
            best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return best, best_state, history


def _save_default(out: Path, state: dict[str, Any], summary: dict[str, Any]) -> None:
    """Write a default-encoder safetensors file atomically (temp file, then rename)."""
    from agl_bench.encoders.default import DEFAULT_ARCH, FORMAT

    st = require("safetensors.torch")
    meta = {"format": FORMAT, "arch": json.dumps(DEFAULT_ARCH), "info": json.dumps(summary)}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    st.save_file({k: v.contiguous() for k, v in state.items()}, str(tmp), metadata=meta)
    tmp.replace(out)


def _train_default_aerial(
    manifest: Manifest,
    out: Path,
    epochs: int,
    areas_per_batch: int,
    lr: float,
    seed: int,
    max_areas: int | None,
    device: str | None,
    progress: bool,
) -> dict[str, Any]:
    """The ``aerial`` target of :func:`train_default`."""
    from agl_bench.encoders._torch import images_to_tensor
    from agl_bench.encoders.default import DEFAULT_ARCH, MEAN, STD, DefaultModel

    require("safetensors.torch")  # missing: say so before training, not after

    if epochs < 1 or areas_per_batch < 1:
        raise EncoderError(
            f"need epochs >= 1 and areas_per_batch >= 1, got epochs={epochs}, "
            f"areas_per_batch={areas_per_batch}"
        )
    dev = pick_device(device)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    train = view_pairs(manifest, "train", progress, max_areas)
    val_split = "val" if "val" in manifest.splits else "test"
    val = view_pairs(manifest, val_split, progress)
    n_areas, n_cells = train.observe.shape[:2]
    size = DEFAULT_ARCH["image_size"]
    model = DefaultModel(DEFAULT_ARCH).to(dev)

    def tensor(images: np.ndarray) -> Any:
        flat = images.reshape(-1, *images.shape[2:])
        return images_to_tensor(flat, (size, size), MEAN, STD, dev, torch.float32)

    def evaluate_val() -> float:
        model.eval()
        fixed = torch.Generator(device=dev).manual_seed(seed + 1)
        with torch.inference_mode():
            keys, queries = [], []
            for a in range(len(val.area_ids)):
                keys.append(F.normalize(model.aerial(tensor(val.observe[a : a + 1])), dim=-1))
                goal = _photometric(tensor(val.goal[a : a + 1]), fixed)
                queries.append(F.normalize(model.aerial(goal), dim=-1))
            k, q = torch.stack(keys).cpu().numpy(), torch.stack(queries).cpu().numpy()
        model.train()
        return within_area_top1(q, k)

    def batch_loss(pick: np.ndarray) -> Any:
        pick = np.sort(pick)
        x_obs = _photometric(tensor(train.observe[pick]))
        x_goal = _photometric(tensor(train.goal[pick]))
        return info_nce(model.aerial(x_obs), model.aerial(x_goal), model.logit_scale)

    best, best_state, history = _fit(
        model,
        [*model.aerial.parameters(), model.logit_scale],
        lr,
        epochs,
        max(1, -(-n_areas // areas_per_batch)),
        n_areas,
        areas_per_batch,
        rng,
        batch_loss,
        evaluate_val,
        "train default encoder (aerial)",
        progress,
    )
    summary = {
        "target": "aerial",
        "manifest_id": manifest.id,
        "manifest_sha256": manifest.sha256,
        "epochs": epochs,
        "areas_per_batch": areas_per_batch,
        "lr": lr,
        "seed": seed,
        "max_areas": max_areas,
        "train_pairs": int(n_areas * n_cells),
        "best_val_top1": best,
        "val_chance": 1.0 / n_cells,
        "val_split": val_split,
        "seconds": round(time.perf_counter() - t0, 1),
        "history": history,
        "note": "image tower trained on (observed cell, goal cell) pairs; the text projection "
        "is untrained, so this encoder refuses text goals",
        "command": f"agl-bench train-encoder default --manifest {manifest.id} --target aerial "
        f"--epochs {epochs} --seed {seed} --max-areas {max_areas} --out OUT",
    }
    _save_default(out, best_state, summary)
    return summary


# -- satellite tower -----------------------------------------------------------------------------
SATELLITE_FORMAT = "agl-bench-satellite-tower"


def train_satellite(
    clip: Any,
    aerial: np.ndarray,
    targets: np.ndarray | Sequence[str],
    target: str,
    out: str | Path,
    epochs: int = 10,
    batch_size: int = 256,
    lr: float = 1e-4,
    seed: int = 0,
    progress: bool = True,
    extra_info: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train a satellite tower for an open_clip encoder and write it to ``out`` (safetensors).

    Args:
        clip: An :class:`~agl_bench.encoders.openclip.OpenClipEncoder` (its towers stay frozen).
        aerial: ``(n, h, w, 3)`` uint8 aerial patches.
        targets: Co-located ground photos ``(n, h, w, 3)`` (``target="ground"``, the paper's
            objective) or the patches' texts (``target="text"``).
        target: ``ground`` or ``text``.
        out: File to write; an encoder JSON naming it is written beside it.
        epochs, batch_size, lr, seed: Training settings (the paper: Adam, lr 1e-4, batch 256).
    """
    st = require("safetensors.torch")
    if target not in ("ground", "text"):
        raise EncoderError(f"target must be 'ground' or 'text', got target={target!r}")
    if len(aerial) != len(targets) or len(aerial) < 2:
        raise EncoderError(
            f"need >= 2 aligned (aerial, {target}) pairs, got {len(aerial)} and {len(targets)}"
        )
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    if target == "ground":
        goal = clip.encode_ground(np.asarray(targets))
    else:
        goal = clip.encode_text(list(targets))
    goal_t = torch.from_numpy(goal).to(clip.device)
    tower = copy.deepcopy(clip.model.visual)  # the paper: CLIP image-tower architecture
    tower = tower.float().to(clip.device).train()
    for p in tower.parameters():
        p.requires_grad_(True)
    logit_scale = torch.nn.Parameter(torch.tensor(float(np.log(1 / 0.07)), device=clip.device))
    opt = torch.optim.Adam([*tower.parameters(), logit_scale], lr=lr)
    n = len(aerial)
    bs = min(batch_size, n)
    history = []
    for epoch in tqdm(range(epochs), desc="train satellite tower", disable=not progress):
        order = rng.permutation(n)
        losses = []
        for s in range(0, n - bs + 1, bs):
            pick = order[s : s + bs]
            x = clip.preprocess_aerial(aerial[pick], torch.float32)
            loss = info_nce(
                tower(x), goal_t[torch.as_tensor(pick, device=clip.device)], logit_scale
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        history.append({"epoch": epoch + 1, "loss": float(np.mean(losses))})
    summary = {
        "model": clip.model_name,
        "pretrained": clip.pretrained_label,
        "base_encoder_id": clip.encoder_id,
        "target": target,
        "pairs": int(n),
        "epochs": epochs,
        "batch_size": bs,
        "lr": lr,
        "seed": seed,
        "seconds": round(time.perf_counter() - t0, 1),
        "history": history,
        **(extra_info or {}),
    }
    meta = {"format": SATELLITE_FORMAT, "info": json.dumps(summary)}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in tower.state_dict().items()}
    tmp = out.with_name(f".{out.name}.tmp")
    st.save_file(state, str(tmp), metadata=meta)
    tmp.replace(out)
    return summary


def satellite_pairs(
    manifest: Manifest, split: str, target: str, image_size: int
) -> tuple[np.ndarray, np.ndarray | list[str]]:
    """Co-located training pairs of a manifest split.

    ``target="ground"``: (goal cell patch, ground photo) for every episode with a photo;
    ``target="text"``: (cell patch, cell text) for every cell.
    """
    store = AreaStore(manifest, cache_size=8)
    if target == "text":
        pairs = cell_pairs(manifest, split)
        return (
            pairs.cells.reshape(-1, *pairs.cells.shape[2:]),
            [t[0] for area in pairs.texts for t in area],
        )
    if "ground" not in manifest.modalities:
        raise EncoderError(
            f"manifest {manifest.id} has no ground photos (modalities: "
            f"{', '.join(manifest.modalities)}); use --target text, or a manifest with ground "
            f"photos such as MM-GAG"
        )
    try:
        episodes = manifest.episodes(split)
    except Exception as exc:
        raise EncoderError(f"split {split!r} of {manifest.id} has no episodes: {exc}") from exc
    seen: set[tuple[str, str]] = set()
    aerial, ground = [], []
    for e in episodes:
        if e.ground is None or (e.area_id, e.ground) in seen:
            continue
        seen.add((e.area_id, e.ground))
        gr, gc = e.goal[0] + e.window[0], e.goal[1] + e.window[1]
        aerial.append(store.cells(e.area_id, "goal")[gr, gc])
        ground.append(store.ground(e.ground, (image_size, image_size)))
    if len(aerial) < 2:
        raise EncoderError(f"split {split!r} of {manifest.id} has fewer than 2 ground photos")
    return np.stack(aerial), np.stack(ground)
