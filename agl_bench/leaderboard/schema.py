"""JSON Schemas of the leaderboard (draft 2020-12) and the checks that apply them.

Two schema files ship beside this module:

* ``leaderboard.schema.json``: a leaderboard file (``LEADERBOARD_SCHEMA_VERSION``).
* ``submission.schema.json``: a results file as the leaderboard accepts it (results schema 1,
  every metric finite, every success ratio in ``[0, 1]``).

Validation uses the ``jsonschema`` package (a dependency of agl-bench itself). Errors name
the file and the JSON location of the first problem, e.g. ``metrics.per_distance["4"].sr``.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

from agl_bench.core.errors import DependencyError, LeaderboardError
from agl_bench.data.io import json_location

__all__ = ["json_location", "leaderboard_schema", "submission_schema", "validate"]

HERE = Path(__file__).resolve().parent
LEADERBOARD_SCHEMA_VERSION = 1
LEADERBOARD_SCHEMA_FILE = HERE / "leaderboard.schema.json"
SUBMISSION_SCHEMA_FILE = HERE / "submission.schema.json"


@cache
def _schema(path: Path) -> dict[str, Any]:
    with open(path, encoding="utf-8") as handle:
        data: dict[str, Any] = json.load(handle)
    return data


def leaderboard_schema() -> dict[str, Any]:
    """The JSON Schema of a leaderboard file."""
    return _schema(LEADERBOARD_SCHEMA_FILE)


def submission_schema() -> dict[str, Any]:
    """The JSON Schema of a results file submitted to the leaderboard."""
    return _schema(SUBMISSION_SCHEMA_FILE)


def validate(doc: Any, schema: dict[str, Any], what: str) -> None:
    """Raise :class:`LeaderboardError` naming the first (most relevant) schema violation."""
    try:
        from jsonschema import Draft202012Validator
        from jsonschema.exceptions import best_match
    except ImportError:
        raise DependencyError(
            "the leaderboard validates files with jsonschema, a dependency of agl-bench that is "
            "not installed here; run pip install 'jsonschema>=4.18'"
        ) from None
    validator = Draft202012Validator(schema)
    error = best_match(validator.iter_errors(doc))
    if error is None:
        return
    where = json_location(error.absolute_path)
    if error.validator == "maxLength" and isinstance(error.instance, str):
        most = error.validator_value
        message = f"a string of {len(error.instance)} characters; the most is {most}"
    elif len(error.message) > 300:  # never echo a huge value
        message = error.message[:300] + "..."
    else:
        message = error.message
    raise LeaderboardError(
        f"{what} does not follow its schema: at {where}: {message}. "
        f"Fix that field (the schema is {Path(str(schema.get('$id', ''))).name or 'built in'})"
    )
