"""Natural-language descriptions of synthetic-world cells, generated from their semantics."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from agl_bench.worlds import _portable as P

_COMPASS: tuple[str, ...] = (
    "east",
    "north-east",
    "north",
    "north-west",
    "west",
    "south-west",
    "south",
    "south-east",
)


def compass(dx: float, dy: float) -> str:
    """8-way compass name of a displacement (``dx`` east, ``dy`` south)."""
    sector = round(math.degrees(P.atan2(-dy, dx)) / 45.0) % 8
    return _COMPASS[sector]


def sector(fx: float, fy: float) -> str:
    """Name of the part of a cell at fractional position (fx, fy), e.g. ``"north-west"``.

    Returns ``"centre"`` for the middle ninth of the cell.
    """
    ns = "north" if fy < 0.38 else ("south" if fy > 0.62 else "")
    ew = "west" if fx < 0.38 else ("east" if fx > 0.62 else "")
    if ns and ew:
        return f"{ns}-{ew}"
    return ns or ew or "centre"


def line_direction(angle: float) -> str:
    """Name of the orientation of a linear feature with image-frame angle (radians, y south)."""
    deg = math.degrees(angle) % 180.0
    if deg < 22.5 or deg >= 157.5:
        return "east-west"
    if deg < 67.5:
        return "north-west to south-east"
    if deg < 112.5:
        return "north-south"
    return "north-east to south-west"


_CROP_ADJ: dict[str, str] = {
    "wheat": "golden wheat",
    "green crop": "green",
    "ploughed": "ploughed brown",
    "stubble": "pale stubble",
    "maize": "dark green maize",
    "rapeseed": "bright yellow rapeseed",
    "lavender": "purple lavender",
}
_CROP_NOUN: dict[str, str] = {
    "wheat": "golden wheat",
    "green crop": "green crops",
    "ploughed": "ploughed earth",
    "stubble": "pale stubble",
    "maize": "tall maize",
    "rapeseed": "yellow rapeseed",
    "lavender": "purple lavender",
}

# Landmark names; a trailing "+" marks a plural noun phrase.
_LANDMARK_NAMES: dict[str, tuple[str, ...]] = {
    "pond": ("a small pond", "a round pond"),
    "church": ("a cross-shaped church", "a church in its green churchyard"),
    "sports pitch": ("a sports pitch", "a striped football pitch"),
    "quarry": ("an open quarry pit", "a terraced quarry"),
    "solar farm": ("a solar farm", "rows of dark solar panels+"),
    "greenhouses": ("a block of greenhouses", "long white greenhouses+"),
    "orchard": ("an orchard", "an orchard of neat tree rows"),
    "car park": ("a car park", "a parking lot"),
    "silos": ("three round silos+", "a row of grain silos"),
    "farmstead": ("a farmstead with barns", "a farmyard with large barns"),
    "lighthouse": ("a lighthouse", "a white lighthouse"),
    "pier": ("a wooden pier", "a pier reaching into the sea"),
    "clearing": ("a clearing with a hut", "a woodland clearing"),
    "market square": ("the paved market square", "the market square with its fountain"),
}
_VERBS: tuple[tuple[str, str], ...] = (("sits", "sit"), ("lies", "lie"), ("stands", "stand"))


def _pick(rng: np.random.Generator, options: Sequence[str]) -> str:
    return options[int(rng.integers(len(options)))]


def _where(pos: str, rng: np.random.Generator) -> str:
    """Phrase for a part of the cell: 'in the north-west corner', 'near the centre', ..."""
    if pos == "centre":
        return _pick(rng, ("near the centre", "in the middle"))
    if "-" in pos:
        return _pick(rng, (f"in the {pos} corner", f"in the {pos}"))
    return _pick(rng, (f"on the {pos} side", f"in the {pos}ern part", f"along the {pos} edge"))


def _direction_phrase(direction: str) -> str:
    if "to" in direction:
        return f"diagonally from {direction}"
    return direction


def _noun(cls: str, sem: dict[str, Any], rng: np.random.Generator) -> str:
    if cls == "urban":
        bf = sem["building_fraction"]
        if bf > 0.2:
            opts = ["dense town blocks", "tightly packed town buildings"]
            if sem["distance_to_town_centre"] < 0.8:
                opts.append("the crowded heart of the town")
            return _pick(rng, opts)
        if bf > 0.09:
            return _pick(rng, ("residential streets", "suburban housing", "houses and gardens"))
        return _pick(rng, ("scattered houses and gardens", "the thinning edge of the town"))
    if cls == "field":
        crops = [c for c in sem["crops"] if c != "pasture"][:2]
        adj = [_CROP_ADJ[c] for c in crops] or ["cultivated"]
        if len(adj) == 1:
            noun = _CROP_NOUN.get(crops[0], "crops") if crops else "crops"
            return _pick(rng, (f"fields of {noun}", f"{adj[0]} fields"))
        return _pick(
            rng, (f"a patchwork of {adj[0]} and {adj[1]} fields", f"{adj[0]} and {adj[1]} fields")
        )
    if cls == "grass":
        return _pick(rng, ("open pasture", "grassland", "green meadows", "grazing pasture"))
    if cls == "forest":
        return _pick(rng, ("dense woodland", "forest", "thick woods", "woodland"))
    if cls == "water":
        if sem["lake"]:
            return _pick(rng, ("a lake", "the open water of a lake"))
        return _pick(rng, ("a broad river", "the river"))
    if cls == "sea":
        return _pick(rng, ("open sea", "deep blue sea"))
    if cls == "beach":
        return _pick(rng, ("a sandy beach", "sand and beach"))
    return _pick(rng, ("a road junction", "roads and verges"))


def _land_use_clause(sem: dict[str, Any], rng: np.random.Generator) -> str:
    dom = _noun(sem["dominant"], sem, rng)
    sec_cls = sem["secondary"]
    if sec_cls is None:
        if sem["land_use"][sem["dominant"]] >= 0.9:
            return _pick(rng, (f"almost entirely {dom}", f"{dom} from edge to edge"))
        return _pick(rng, (f"mostly {dom}", f"predominantly {dom}"))
    sec = _noun(sec_cls, sem, rng)
    pos = sem["secondary_position"]
    if pos == "centre":
        return _pick(rng, (f"{dom} mixed with {sec}", f"{dom} and {sec}"))
    return _pick(
        rng,
        (
            f"{dom} with {sec} to the {pos}",
            f"{dom}, giving way to {sec} in the {pos}",
            f"mostly {dom}, with {sec} on the {pos} side",
        ),
    )


def _join(items: Sequence[str]) -> str:
    """'a', 'a and b', 'a, b and c'."""
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


_NUMBER_WORDS = {2: "two", 3: "three", 4: "four", 5: "five"}


def _linear_clauses(
    sem: dict[str, Any], rng: np.random.Generator, allow_with: bool
) -> list[tuple[str, str]]:
    """Linear features as (clause attached to the first sentence, stand-alone clause) pairs.

    ``allow_with`` is False when the first sentence already has a "with" clause.
    """
    out: list[tuple[str, str]] = []
    roads = sem["roads"]
    if len(roads) >= 2:
        dirs = _join(sorted({r["direction"] for r in roads}))
        count = _NUMBER_WORDS.get(len(roads), str(len(roads)))
        attached = [f"where main roads ({dirs}) meet", f"crossed by {count} main roads ({dirs})"]
        out.append((_pick(rng, attached), f"main roads ({dirs}) meet here"))
    elif roads:
        d = _direction_phrase(roads[0]["direction"])
        attached = [f"crossed by a main road running {d}"]
        if allow_with:
            attached.append(f"with a main road running {d}")
        out.append((_pick(rng, attached), f"a main road runs {d}"))
    if sem["river"] is not None:
        d = _direction_phrase(sem["river"]["direction"])
        attached = [f"cut by a river flowing {d}"]
        if allow_with:
            attached.append(f"with a river running {d}")
        out.append((_pick(rng, attached), f"a river flows {d}"))
    if sem["street_grid"]:
        attached = ["laid out on a grid of streets"]
        if allow_with:
            attached.append("with a regular street grid")
        out.append((_pick(rng, attached), "streets form a regular grid"))
    return out


def _landmark_clause(kind: str, position: str, rng: np.random.Generator) -> str:
    name = _pick(rng, _LANDMARK_NAMES[kind])
    plural = name.endswith("+")
    verb = _pick(rng, [v[1] if plural else v[0] for v in _VERBS])
    return f"{name.rstrip('+')} {verb} {_where(position, rng)}"


def _extras(sem: dict[str, Any], rng: np.random.Generator) -> list[str]:
    """Point features and context, most identifying first."""
    out = [_landmark_clause(lm["kind"], lm["position"], rng) for lm in sem["landmarks"]]
    if sem["bridge"] is not None:
        where = _where(sem["bridge"]["position"], rng)
        bridges = (
            f"a bridge carries the road over the water {where}",
            f"the road crosses the water on a bridge {where}",
        )
        out.append(_pick(rng, bridges))
    crop = sem["notable_crop"]
    field_named = "field" in (sem["dominant"], sem["secondary"])
    if crop is not None and not (field_named and crop["name"] in sem["crops"][:2]):
        where = "near the centre" if crop["position"] == "centre" else f"to the {crop['position']}"
        out.append(f"a {_CROP_ADJ[crop['name']]} field lies {where}")
    if sem["sea_side"] is not None and sem["dominant"] != "sea":
        beach = " beyond a sandy beach" if sem["land_use"]["beach"] > 0.02 else ""
        out.append(f"the sea lies to the {sem['sea_side']}{beach}")
    elif sem["sea_side"] is not None and sem["secondary"] is None:
        out.append(f"the shore is to the {_opposite(sem['sea_side'])}")
    if sem["lake"] and sem["dominant"] != "water":
        out.append(_pick(rng, ("the shore of a lake cuts in", "part of a lake is visible")))
    town_dir = sem["direction_to_town_centre"]
    if town_dir != "here" and (sem["building_fraction"] > 0.01 or not out):
        if sem["building_fraction"] > 0.15:
            out.append(f"the town centre is to the {town_dir}")
        else:
            towns = (
                f"houses grow denser toward the {town_dir}",
                f"the town lies to the {town_dir}",
            )
            out.append(_pick(rng, towns))
    return out


def _opposite(direction: str) -> str:
    swap = {"north": "south", "south": "north", "east": "west", "west": "east"}
    return "-".join(swap[p] for p in direction.split("-"))


def _capitalise(text: str) -> str:
    return text[:1].upper() + text[1:]


def describe_cell(sem: dict[str, Any], rng: np.random.Generator) -> str:
    """One or two English sentences describing a cell.

    Args:
        sem: The cell's semantics (see ``SyntheticArea.cell_semantics``).
        rng: Generator used to vary the phrasing.

    Returns:
        The description, e.g. ``"Golden wheat fields with forest to the north-east, crossed by
        a main road running north-south. A small pond sits in the north-west corner."``.
    """
    first = _land_use_clause(sem, rng)
    linear = _linear_clauses(sem, rng, allow_with=" with " not in first)
    extras = _extras(sem, rng)
    if linear:
        first += ", " + linear[0][0]
    rest = [standalone for _, standalone in linear[1:]] + extras
    text = _capitalise(first) + "."
    if rest:
        rest = rest[:2]
        joiner = _pick(rng, ("; ", " and ")) if len(rest) == 2 else ""
        text += " " + _capitalise(joiner.join(rest)) + "."
    return text
