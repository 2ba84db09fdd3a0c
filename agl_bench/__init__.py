"""agl-bench: a benchmark toolkit for active geo-localization (AGL).

Importing the package registers the gymnasium environment ``agl_bench/AGL-v0``.
"""

from __future__ import annotations

__version__ = "0.1.0"

from agl_bench.env import ENV_ID, register

register()

__all__ = ["ENV_ID", "__version__"]
