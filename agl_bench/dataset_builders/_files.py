"""Listing source folders the same way on every platform: junk that copies and archives leave
behind is ignored by name, so it can neither become a scene nor move one.

Ignored by name: macOS resource forks ``._*`` and ``.DS_Store``, the ``__MACOSX`` folder of zip
archives, Windows ``Thumbs.db`` and ``desktop.ini``.
"""

from __future__ import annotations

from pathlib import Path

JUNK_NAMES = frozenset({".ds_store", "thumbs.db", "desktop.ini", "__macosx"})
JUNK_RULE = "files named ._*, .DS_Store, Thumbs.db, desktop.ini and __MACOSX/ are ignored"


def is_junk(name: str) -> bool:
    """True for files that operating systems and archivers add beside real data."""
    return name.startswith("._") or name.lower() in JUNK_NAMES


def list_files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    """Files of ``folder`` (not recursive) whose suffix is one of ``suffixes`` (lower case),
    junk left out, sorted by name; an absent folder has none."""
    if not folder.is_dir():
        return []
    return sorted(
        p
        for p in folder.iterdir()
        if not is_junk(p.name) and p.suffix.lower() in suffixes and p.is_file()
    )


def list_dirs(folder: Path) -> list[Path]:
    """Sub-folders of ``folder``, junk left out, sorted by name."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if not is_junk(p.name) and p.is_dir())


def listing(folder: Path, limit: int = 10) -> str:
    """The first names in ``folder`` (junk left out), for an error message."""
    names = sorted(p.name for p in folder.iterdir() if not is_junk(p.name))[:limit]
    return ", ".join(names) or "an empty folder"
