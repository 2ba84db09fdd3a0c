"""One hierarchy of user-facing errors.

Every error says what was expected, what it got (``name=value``) and how to fix it. The CLI turns
any :class:`AglError` into a message on stderr and exit status 1, without a traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class AglError(Exception):
    """Base class of every error a user can cause and fix."""


class NotFoundError(AglError, LookupError):
    """A name (agent, dataset, episode, split) that is not known."""


class ManifestError(AglError):
    """A manifest that is missing, malformed, tampered or inconsistent."""


class ManifestExistsError(ManifestError):
    """A manifest version exists already with other content (versions are immutable)."""


class ProtocolError(AglError, ValueError):
    """A protocol setting the grid or the manifest cannot have (distance, budget, modality)."""


class ResultsError(AglError):
    """A results file that is missing, malformed or of another schema."""


class LeaderboardError(AglError):
    """A submission the leaderboard refuses, or a leaderboard file that is malformed."""


class DatasetNotFoundError(AglError):
    """Source files of a dataset are not where the user said."""


class DependencyError(AglError, ImportError):
    """An optional dependency is missing; the message holds the pip command."""


def closest(name: str, choices: Iterable[str]) -> str:
    """Return ``" Did you mean 'x'?"`` for the closest choice, or an empty string (also for a
    name that is not a string at all: JSON can hand any value here)."""
    if not isinstance(name, str):
        return ""
    match = difflib.get_close_matches(name, [str(c) for c in choices], n=1, cutoff=0.5)
    return f" Did you mean {match[0]!r}?" if match else ""


def unknown(kind: str, name: str, choices: Iterable[str]) -> NotFoundError:
    """Build the error for an unknown name, listing the known ones and the closest match."""
    known = sorted(choices)
    listed = ", ".join(known) if known else "(none)"
    return NotFoundError(f"unknown {kind} {name!r}.{closest(name, known)} Known {kind}s: {listed}.")


class DatasetFormatError(AglError):
    """Source files of a dataset that exist but are not in the format the builder reads."""


class DownloadError(AglError):
    """A download that failed after its retries, or whose size or sha256 does not match."""


class EncoderError(AglError, ValueError):
    """An encoder spec, checkpoint or input the encoders cannot use."""


class CacheError(AglError):
    """An embedding cache that cannot be read or written."""


class CheckpointError(AglError):
    """An agent checkpoint that is missing, malformed, or made for another encoder or grid."""


class TrainingError(AglError):
    """Training settings an agent cannot train with (unknown agent, bad steps, other manifest)."""
