"""Published numbers of the GOMAA-Geo paper, as ``reported`` leaderboard entries.

These are the authors' success ratios on their data (Masa, MM-GAG, xBD), copied digit for digit
from the paper's tables. agl-bench did not measure them and cannot recompute them: they have no
per-episode records, no episode counts and no intervals. Every view keeps them apart from the
verified entries. The mean SR of a reported entry is the mean of its per-C values, computed here
(the paper states per-C values only).
"""

from __future__ import annotations

import re
from typing import Any

CITATION_KEY = "sarkar2024gomaa"
CITATION_TEXT = (
    "Sarkar, Sastry, Pirinen, Zhang, Jacobs, Vorobeychik (2024). "
    '"GOMAA-Geo: GOal Modality Agnostic Active Geo-localization"'
)
CITATION_SHORT = "Sarkar et al. 2024"

DISTANCES_5 = (4, 5, 6, 7, 8)
DISTANCES_10 = (12, 13, 14, 15, 16)

#: (dataset, method, SR per C) on the 5 x 5 grid, B = 10, aerial goals (Table 1).
TABLE_1: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("Masa", "Random", ("0.1412", "0.0584", "0.0640", "0.0247", "0.0236")),
    ("Masa", "PPO", ("0.1427", "0.1775", "0.1921", "0.2269", "0.2595")),
    ("Masa", "DiT", ("0.2011", "0.2956", "0.3567", "0.4216", "0.4559")),
    ("Masa", "AiRLoc", ("0.1786", "0.1561", "0.2134", "0.2415", "0.2393")),
    ("Masa", "GOMAA-Geo", ("0.4090", "0.5056", "0.7168", "0.8034", "0.7854")),
    ("MM-GAG", "Random", ("0.1412", "0.0584", "0.0640", "0.0247", "0.0236")),
    ("MM-GAG", "PPO", ("0.1489", "0.1854", "0.1879", "0.2176", "0.2432")),
    ("MM-GAG", "DiT", ("0.2023", "0.2856", "0.3516", "0.4190", "0.4423")),
    ("MM-GAG", "AiRLoc", ("0.1745", "0.1689", "0.2019", "0.2156", "0.2290")),
    ("MM-GAG", "GOMAA-Geo", ("0.4085", "0.5064", "0.6638", "0.7362", "0.7021")),
)

#: GOMAA-Geo on MM-GAG per goal modality (Table 2). Its aerial row equals Table 1's MM-GAG
#: GOMAA-Geo row, so only the text and ground rows become new entries.
TABLE_2: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("text", ("0.4000", "0.4978", "0.6766", "0.7702", "0.6595")),
    ("ground", ("0.4383", "0.5150", "0.6808", "0.7489", "0.6893")),
    ("aerial", ("0.4085", "0.5064", "0.6638", "0.7362", "0.7021")),
)

#: Zero-shot on xBD, goals are pre-disaster aerial patches (Table 3).
TABLE_3: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("xBD-pre", "Random", ("0.1412", "0.0584", "0.0640", "0.0247", "0.0236")),
    ("xBD-pre", "PPO", ("0.1237", "0.1262", "0.1425", "0.1737", "0.2075")),
    ("xBD-pre", "DiT", ("0.1132", "0.2341", "0.3198", "0.3664", "0.3772")),
    ("xBD-pre", "AiRLoc", ("0.1191", "0.1254", "0.1436", "0.1676", "0.2021")),
    ("xBD-pre", "GOMAA-Geo", ("0.3825", "0.4737", "0.6808", "0.7489", "0.7125")),
    ("xBD-disaster", "Random", ("0.1412", "0.0584", "0.0640", "0.0247", "0.0236")),
    ("xBD-disaster", "PPO", ("0.1132", "0.1146", "0.1292", "0.1665", "0.1953")),
    ("xBD-disaster", "DiT", ("0.1012", "0.2389", "0.3067", "0.3390", "0.3543")),
    ("xBD-disaster", "AiRLoc", ("0.1201", "0.1298", "0.1507", "0.1631", "0.1989")),
    ("xBD-disaster", "GOMAA-Geo", ("0.4002", "0.4632", "0.6553", "0.7391", "0.6942")),
)

#: Grid-size generalisation: 10 x 10, B = 20, models trained on 5 x 5.
TABLE_GRID10: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("Masa", "Random", ("0.0314", "0.0280", "0.0157", "0.0112", "0.0101")),
    ("Masa", "DiT", ("0.0923", "0.1015", "0.0876", "0.0864", "0.0932")),
    ("Masa", "GOMAA-Geo", ("0.2427", "0.2360", "0.2438", "0.2685", "0.2685")),
    ("xBD-disaster", "Random", ("0.0314", "0.0280", "0.0157", "0.0112", "0.0101")),
    ("xBD-disaster", "DiT", ("0.0912", "0.0767", "0.1010", "0.1243", "0.1165")),
    ("xBD-disaster", "GOMAA-Geo", ("0.2475", "0.2162", "0.2500", "0.2650", "0.2487")),
)

GRID10_NOTE = (
    "the paper's 10 x 10 Random row is far above the exact random-walk SR for B = 20; "
    "the paper does not say why"
)


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _entry(
    dataset: str,
    method: str,
    values: tuple[str, ...],
    source: str,
    modality: str = "aerial",
    grid: int = 5,
    note: str | None = None,
) -> dict[str, Any]:
    distances = DISTANCES_5 if grid == 5 else DISTANCES_10
    per_c = [float(v) for v in values]
    entry: dict[str, Any] = {
        "id": f"r-{_slug(dataset)}-{grid}x{grid}-{modality}-{_slug(method)}",
        "kind": "reported",
        "name": method,
        "agent": {"name": method, "privileged": False},
        "track": {
            "dataset": dataset,
            "split": "test",
            "grid": {"rows": grid, "cols": grid},
            "budget": 2 * grid,
            "modality": modality,
            "distances": list(distances),
        },
        "sr": round(sum(per_c) / len(per_c), 6),
        "per_distance": {str(c): {"sr": v} for c, v in zip(distances, per_c, strict=True)},
        "citation": {"key": CITATION_KEY, "text": CITATION_TEXT, "source": source},
    }
    if note:
        entry["note"] = note
    return entry


def reported_entries() -> list[dict[str, Any]]:
    """Every reported entry, in table order (Tables 1, 2, 3, then the 10 x 10 table)."""
    out = [
        _entry(d, m, v, "Tables 1 and 2" if (d, m) == ("MM-GAG", "GOMAA-Geo") else "Table 1")
        for d, m, v in TABLE_1
    ]
    for modality, values in TABLE_2:
        if modality == "aerial":
            continue
        out.append(_entry("MM-GAG", "GOMAA-Geo", values, "Table 2", modality=modality))
    out += [
        _entry(d, m, v, "Table 3", note="goals are pre-disaster aerial patches")
        for d, m, v in TABLE_3
    ]
    out += [
        _entry(
            d,
            m,
            v,
            "grid-size generalisation table",
            grid=10,
            note=GRID10_NOTE if m == "Random" else "trained on 5 x 5",
        )
        for d, m, v in TABLE_GRID10
    ]
    return out
