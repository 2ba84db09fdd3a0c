"""What every dataset builder provides, so that ``agl-bench build NAME`` can drive it.

A builder is a class with:

* ``name`` and ``summary`` class attributes;
* ``add_arguments(parser)``: its own command-line flags (keep imports of heavy libraries such as
  rasterio inside methods, so that ``agl-bench --help`` stays fast);
* ``from_args(args)``: build an instance from parsed flags;
* ``build(root, progress=True) -> (path, created)``: write the manifest under ``root`` with
  :class:`agl_bench.manifest.ManifestWriter` (atomic, immutable versions) and return its folder
  and whether it was new.

Optional metadata, read by ``agl-bench export`` for the dataset card (``licence``: the terms in
words, as the dataset states them; ``licence_id``: the Hugging Face licence identifier, ``other``
when none fits; ``citation``: BibTeX; ``homepage``). A builder without them exports with the
licence ``unknown``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import ClassVar, Protocol, runtime_checkable


@runtime_checkable
class DatasetBuilder(Protocol):
    name: ClassVar[str]
    summary: ClassVar[str]
    # Optional (see the module docstring): licence, licence_id, citation, homepage.

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None: ...

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> DatasetBuilder: ...

    def build(self, root: str | os.PathLike[str], progress: bool = True) -> tuple[Path, bool]: ...


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags every builder shares: ``--out``, ``--version``, ``--protocol-seed``, ``--quiet``."""
    parser.add_argument("--out", help="folder that will hold the manifest (default: the data home)")
    parser.add_argument("--version", type=int, default=1, help="manifest version (default 1)")
    parser.add_argument("--protocol-seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


#: The paper that defines the task (the GOMAA-Geo protocol), as BibTeX.
GOMAA_GEO_BIBTEX = """@inproceedings{sarkar2024gomaa,
  title     = {GOMAA-Geo: GOal Modality Agnostic Active Geo-localization},
  author    = {Sarkar, Anindya and Sastry, Srikumar and Pirinen, Aleksis and Zhang, Chongjie and
               Jacobs, Nathan and Vorobeychik, Yevgeniy},
  booktitle = {Advances in Neural Information Processing Systems (NeurIPS)},
  year      = {2024}
}"""
