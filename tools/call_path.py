"""Follow ``agl_bench.evaluate``'s ``manifest`` argument through the calls, and count.

Runs ``agl_bench.evaluate("random", manifest=<folder>, trials=1)`` on a small synthetic
manifest under a profiler hook that notes every call, from another module, of an
``agl_bench`` function one of whose arguments (other than ``self``: the manifest's own methods
read it, they do not pass it on) is the loaded manifest (a ``Manifest``); ``--all`` notes
every such call, a module's calls to its own helpers and the manifest's methods included.
It prints, in call order, the modules those calls are in:

* ``modules``: distinct modules the manifest passes through;
* ``visits``: such calls that enter another module than their (recorded) caller's;
* ``returns``: visits to a module the path had entered before and left (it is no longer on
  the call stack): the back-and-forth, not the ordinary return of a call to its caller.

Usage (on any checkout: the script imports whatever ``agl_bench`` is on the path)::

    python tools/call_path.py            # prints the counts and the module sequence
    python tools/call_path.py --json     # the same as JSON
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any


def _module(new: str, old: str) -> str:
    """``agl_bench.<new>`` in the layered checkout, ``agl_bench.<old>`` in one before it."""
    import agl_bench

    layered = (Path(agl_bench.__file__ or "").parent / new.split(".")[0]).is_dir()
    return f"agl_bench.{new if layered else old}"


def trace(manifest_dir: str, every: bool = False) -> list[tuple[str, str, tuple[str, ...]]]:
    """``(module, function, modules of the recorded callers on the stack)`` of every call that
    is handed the manifest, in call order."""
    import agl_bench

    kind = importlib.import_module(_module("data.manifest", "manifest")).Manifest
    path: list[tuple[str, str, tuple[str, ...]]] = []
    stack: list[tuple[Any, str]] = []  # (frame, module) of the recorded calls still running

    def hook(frame: Any, event: str, arg: Any) -> None:
        if event == "return":
            if stack and stack[-1][0] is frame:
                stack.pop()
            return
        if event != "call":
            return
        module = frame.f_globals.get("__name__", "")
        if not module.startswith("agl_bench"):
            return
        code = frame.f_code
        names = code.co_varnames[: code.co_argcount + code.co_kwonlyargcount]
        if names and names[0] == "self" and not every:  # its own methods read it
            names = names[1:]
        caller = frame.f_back.f_globals.get("__name__", "") if frame.f_back else ""
        if caller == module and not every:  # a module's own helpers: the path stays there
            return
        if any(isinstance(frame.f_locals.get(n), kind) for n in names):
            path.append((module, code.co_name, tuple(m for _, m in stack)))
            stack.append((frame, module))

    sys.setprofile(hook)
    try:
        agl_bench.evaluate("random", manifest=manifest_dir, trials=1)
    finally:
        sys.setprofile(None)
    return path


def counts(path: list[tuple[str, str, tuple[str, ...]]]) -> dict[str, Any]:
    """``modules`` entered; ``visits``: calls into another module than their recorded caller's;
    ``returns``: visits to a module entered before that is not on the stack any more (the path
    went back to a module it had left, rather than on down)."""
    visits: list[str] = []
    seen: set[str] = set()
    returns = 0
    for module, _function, callers in path:
        if callers and callers[-1] == module:
            continue
        visits.append(module)
        if module in seen and module not in callers:
            returns += 1
        seen.add(module)
    return {
        "modules": len(seen),
        "visits": len(visits),
        "returns": returns,
        "calls": len(path),
        "sequence": visits,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--all", action="store_true", help="count every call handed the manifest")
    args = parser.parse_args()
    builder = importlib.import_module("agl_bench.dataset_builders.synthetic").SyntheticBuilder

    with tempfile.TemporaryDirectory() as tmp:
        folder, _ = builder(n_train=0, n_val=0, n_test=4, cell_px=16).build(tmp, progress=False)
        out = counts(trace(str(folder), args.all))
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(f"modules {out['modules']}, visits {out['visits']}, returns {out['returns']}")
    print(" -> ".join(m.removeprefix("agl_bench.") for m in out["sequence"]))


if __name__ == "__main__":
    main()
