"""Pieces of the command line that scripts rely on: the parser class, JSON output, overwrites.

* :class:`AglArgumentParser` adds "did you mean" to argparse's usage errors (a mistyped flag of
  the subcommand, a mistyped command), with difflib over the option strings that subcommand
  knows; the exit status stays argparse's 2. (Python 3.14's ``suggest_on_error`` does the
  same for choices; this works on every supported Python and also for flags.)
* :func:`print_json` is the one form every ``--json`` output takes: an object, indented,
  keys in a documented order (see docs/cli.md, "Output for scripts").
* :func:`refuse_overwrite` makes writing over an existing results file an explicit choice
  (``--force``), checked before anything is evaluated.

Nothing here imports more than the standard library.
"""

from __future__ import annotations

import argparse
import difflib
import json
import os
import sys
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, NoReturn

from agl_bench.core.errors import AglError


def _suggest(word: str, choices: Iterable[str]) -> str | None:
    match = difflib.get_close_matches(word, sorted(set(choices)), n=1, cutoff=0.6)
    return match[0] if match else None


def _subparsers(parser: argparse.ArgumentParser) -> list[Any]:
    return [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]


class AglArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors suggest the closest known spelling.

    ``agl-bench run --budjet 5`` ends with ``did you mean --budget?`` under the ``run``
    subcommand's usage line; an unknown command suggests the closest command. Exit status 2.
    """

    def parse_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> argparse.Namespace:
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            self._unrecognized(ns, extras)
        return ns

    def _leaf(self, ns: argparse.Namespace) -> argparse.ArgumentParser:
        """The innermost subparser the namespace says was chosen (``build synthetic``)."""
        parser: argparse.ArgumentParser = self
        while True:
            chosen = None
            for action in _subparsers(parser):
                name = getattr(ns, action.dest, None)
                if isinstance(name, str) and name in action.choices:
                    chosen = action.choices[name]
            if chosen is None:
                return parser
            parser = chosen

    def _unrecognized(self, ns: argparse.Namespace, extras: list[str]) -> NoReturn:
        leaf = self._leaf(ns)
        known = [s for a in leaf._actions for s in a.option_strings if s.startswith("--")]
        hints = []
        for token in extras:
            if token.startswith("--"):
                flag = token.split("=", 1)[0]
                guess = _suggest(flag, known)
                if guess is not None and guess != flag:
                    hints.append((flag, guess))
        message = f"unrecognized arguments: {' '.join(extras)}"
        if len(hints) == 1:
            message += f"\ndid you mean {hints[0][1]}?"
        for flag, guess in hints if len(hints) > 1 else ():
            message += f"\n{flag}: did you mean {guess}?"
        leaf.error(message)

    def error(self, message: str) -> NoReturn:
        if "invalid choice:" in message:
            # argparse: "argument COMMAND: invalid choice: 'rn' (choose from 'build', ...)"
            word = message.split("invalid choice:", 1)[1].strip().split(" ", 1)[0].strip("'\"")
            choices = [
                c.strip().strip("'\"")
                for c in message.rsplit("(choose from", 1)[-1].rstrip(")").split(",")
            ]
            guess = _suggest(word, choices)
            if guess is not None and f"did you mean {guess!r}" not in message:
                message += f"\ndid you mean {guess!r}?"
        super().error(message)


def print_json(doc: dict[str, Any]) -> None:
    """Print a ``--json`` document (indented, UTF-8, no NaN) on stdout."""
    sys.stdout.write(json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n")


def refuse_overwrite(path: str | Path, force: bool, flag: str = "--out") -> None:
    """Raise a one-line :class:`AglError` if ``path`` is an existing file and not ``force``.

    A device such as ``/dev/null`` is no results file and is always written to.
    """
    target = Path(path)
    if target.is_symlink():
        raise AglError(
            f"{flag} {target} is a symbolic link; give the file itself (agl-bench never writes "
            f"through a link, which would replace the file it points to)"
        )
    if target.is_dir():
        raise AglError(f"{flag} {target} is a folder; give a file name such as results.json")
    if target.is_file() and not force:
        raise AglError(
            f"{target} exists; pass --force to overwrite it, or {flag} with another file name "
            "(nothing was evaluated)"
        )


@contextmanager
def claimed_output(path: str | Path, force: bool, flag: str = "--out") -> Iterator[None]:
    """Hold ``path`` for one command: :func:`refuse_overwrite`, then an exclusive lock
    (``flock`` on ``.<name>.lock`` beside it, released when the process ends, even by kill -9),
    then the check again under the lock. A second command with the same ``--out`` meanwhile is
    refused at once instead of both passing the check and the later replacing the other."""
    refuse_overwrite(path, force, flag)
    target = Path(path)
    if target.exists() and not target.is_file():  # /dev/null and friends: nothing to claim
        yield
        return
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    lock = target.parent / f".{target.name}.lock"
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_CREAT | os.O_RDWR, 0o644)
    except OSError as exc:
        raise AglError(f"cannot claim {flag} {target} ({exc.strerror}: {lock})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise AglError(
                f"another agl-bench command is writing {target} now (it holds {lock}); wait for "
                f"it to finish, or give {flag} another file name (nothing was evaluated)"
            ) from None
        refuse_overwrite(path, force, flag)  # it may have been written while we waited
        yield
    finally:
        with suppress(OSError):
            lock.unlink()
        os.close(fd)


class LazySubParsersAction(argparse._SubParsersAction):
    """Subparsers whose arguments are added only when that choice is parsed.

    ``agl-bench build --help`` lists every builder from the registry's summaries without
    importing one; ``agl-bench build masa ...`` imports the masa builder alone.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._loaders: dict[str, Any] = {}

    def add_lazy(
        self, name: str, loader: Any, **kwargs: Any
    ) -> argparse.ArgumentParser:  # loader(parser) fills the parser in
        parser: argparse.ArgumentParser = self.add_parser(name, **kwargs)
        self._loaders[name] = loader
        return parser

    def load(self, name: str) -> None:
        loader = self._loaders.pop(name, None)
        if loader is not None:
            loader(self.choices[name])

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        if values and values[0] in self.choices:
            self.load(values[0])
        super().__call__(parser, namespace, values, option_string)


@contextmanager
def announced(message: str, active: bool = True, after: float = 1.0) -> Iterator[None]:
    """Say ``message...`` on stderr if the block is still running after ``after`` seconds (a wait
    that would otherwise pass in silence: importing torch and reading a checkpoint), and how long
    it took once it ends. Nothing is printed for a block that ends sooner."""
    if not active:
        yield
        return
    import threading
    import time

    start = time.perf_counter()
    shown = threading.Event()

    def show() -> None:
        shown.set()
        print(f"{message}...", file=sys.stderr, flush=True)

    timer = threading.Timer(after, show)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if shown.is_set():
            took = time.perf_counter() - start
            print(f"{message}: done in {took:.1f} s", file=sys.stderr, flush=True)


@contextmanager
def quiet_libraries(active: bool = True) -> Iterator[None]:
    """Silence the progress bars of the libraries a command loads (``--quiet``), then restore.

    transformers' "Loading weights" bar follows huggingface_hub's progress-bar switch (read when
    transformers is first imported, so it is set before); ``TQDM_DISABLE`` covers any other
    tqdm bar. Everything is put back afterwards, so a caller in the same process (a test, a
    notebook) keeps its bars.
    """
    if not active:
        yield
        return
    import os

    saved = os.environ.get("TQDM_DISABLE")
    os.environ["TQDM_DISABLE"] = "1"
    hub: Any = None
    with suppress(ImportError):  # without the encoders extra there is nothing to silence
        from huggingface_hub import utils as hub
    hub_was_on = hub is not None and not hub.are_progress_bars_disabled()
    if hub_was_on:
        hub.disable_progress_bars()
    tf = sys.modules.get("transformers.utils.logging")
    tf_was_on = tf is None or tf.is_progress_bar_enabled()
    if tf is not None:
        tf.disable_progress_bar()
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("TQDM_DISABLE", None)
        else:
            os.environ["TQDM_DISABLE"] = saved
        if hub_was_on:
            hub.enable_progress_bars()
        tf = sys.modules.get("transformers.utils.logging")
        if tf is not None and tf_was_on:
            tf.enable_progress_bar()
