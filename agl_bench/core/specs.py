"""Frozen records that travel between builders, manifests, the environment and the scorer.

Each record round-trips through plain JSON (``to_json`` / ``from_json``). They carry no
behaviour beyond validation, so that packages meet only through these specs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from agl_bench.core.errors import ManifestError

SPLITS = ("train", "val", "test")


def _pair(value: Any, what: str) -> tuple[int, int]:
    try:
        a, b = value
        return int(a), int(b)
    except (TypeError, ValueError):
        raise ManifestError(f"{what} must be a pair of integers, got {value!r}") from None


@dataclass(frozen=True)
class Episode:
    """One evaluation episode, fixed at build time.

    Attributes:
        episode_id: Unique id, ``<split>/<area_id>/C<distance>/<k>``.
        area_id: The search area it runs in.
        start: ``(row, col)`` of the start cell on the agent's grid.
        goal: ``(row, col)`` of the goal cell on the agent's grid.
        distance: Manhattan distance ``C`` between start and goal.
        window: For areas with more cells than the agent's grid (MM-GAG), the ``(row, col)`` of
            the window's top-left cell in the area's cell grid; ``(0, 0)`` otherwise.
        ground: Path (relative to the manifest) of the goal's ground-level photo, when any.
        text: Goal text for this episode when it is not the goal cell's own description.
    """

    episode_id: str
    area_id: str
    start: tuple[int, int]
    goal: tuple[int, int]
    distance: int
    window: tuple[int, int] = (0, 0)
    ground: str | None = None
    text: str | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "episode_id": self.episode_id,
            "area_id": self.area_id,
            "start": list(self.start),
            "goal": list(self.goal),
            "distance": self.distance,
            "window": list(self.window),
        }
        if self.ground is not None:
            out["ground"] = self.ground
        if self.text is not None:
            out["text"] = self.text
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Episode:
        try:
            episode = cls(
                episode_id=str(data["episode_id"]),
                area_id=str(data["area_id"]),
                start=_pair(data["start"], "episode start"),
                goal=_pair(data["goal"], "episode goal"),
                distance=int(data["distance"]),
                window=_pair(data.get("window", (0, 0)), "episode window"),
                ground=data.get("ground"),
                text=data.get("text"),
            )
        except KeyError as exc:
            raise ManifestError(f"episode record lacks the key {exc.args[0]!r}: {data}") from None
        real = abs(episode.start[0] - episode.goal[0]) + abs(episode.start[1] - episode.goal[1])
        if real != episode.distance or real == 0:
            raise ManifestError(
                f"episode {episode.episode_id}: start {episode.start} and goal {episode.goal} are "
                f"at distance {real}, but the record says distance={episode.distance}"
            )
        return episode


@dataclass(frozen=True)
class Area:
    """One search area: an image (or one image per cell) cut into a grid of cells.

    Attributes:
        area_id: Unique id within the manifest.
        scene: The source scene it was cut from; a scene never feeds two splits.
        split: ``train``, ``val`` or ``test``.
        cells: ``(rows, cols)`` of the area's own cell grid (the agent's grid, or larger: MM-GAG).
        cell_px: ``(height, width)`` of one cell in pixels.
        image: Path (relative to the manifest) of the area image, or None when ``patches`` is set.
        origin: ``(y, x)`` pixel offset of the grid's top-left corner inside ``image``.
        patches: Row-major paths of one image per cell, instead of one area image.
        goal_image: Path of the image goals are cut from when it differs from ``image``
            (xBD: the agent observes post-disaster, goals are pre-disaster).
        cell_text: Row-major text description per cell, when the dataset has text goals.
        meta: Dataset-specific facts (semantics, footprints, building counts...), JSON only.
    """

    area_id: str
    scene: str
    split: str
    cells: tuple[int, int]
    cell_px: tuple[int, int]
    image: str | None = None
    origin: tuple[int, int] = (0, 0)
    patches: tuple[str, ...] | None = None
    goal_image: str | None = None
    cell_text: tuple[str, ...] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "area_id": self.area_id,
            "scene": self.scene,
            "split": self.split,
            "cells": list(self.cells),
            "cell_px": list(self.cell_px),
            "origin": list(self.origin),
        }
        if self.image is not None:
            out["image"] = self.image
        if self.patches is not None:
            out["patches"] = list(self.patches)
        if self.goal_image is not None:
            out["goal_image"] = self.goal_image
        if self.cell_text is not None:
            out["cell_text"] = list(self.cell_text)
        out["meta"] = self.meta
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Area:
        try:
            area = cls(
                area_id=str(data["area_id"]),
                scene=str(data["scene"]),
                split=str(data["split"]),
                cells=_pair(data["cells"], "area cells"),
                cell_px=_pair(data["cell_px"], "area cell_px"),
                image=data.get("image"),
                origin=_pair(data.get("origin", (0, 0)), "area origin"),
                patches=tuple(data["patches"]) if data.get("patches") is not None else None,
                goal_image=data.get("goal_image"),
                cell_text=tuple(data["cell_text"]) if data.get("cell_text") is not None else None,
                meta=dict(data.get("meta", {})),
            )
        except KeyError as exc:
            raise ManifestError(f"area record lacks the key {exc.args[0]!r}") from None
        n_cells = area.cells[0] * area.cells[1]
        if (area.image is None) == (area.patches is None):
            raise ManifestError(f"area {area.area_id}: give exactly one of 'image' and 'patches'")
        if area.patches is not None and len(area.patches) != n_cells:
            raise ManifestError(
                f"area {area.area_id}: {len(area.patches)} patches for {n_cells} cells"
            )
        if area.cell_text is not None and len(area.cell_text) != n_cells:
            raise ManifestError(
                f"area {area.area_id}: {len(area.cell_text)} cell texts for {n_cells} cells"
            )
        return area
