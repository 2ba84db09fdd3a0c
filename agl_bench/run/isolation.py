"""Isolated evaluation: the agent runs in a sandboxed child process and sees only its observation.

``agl-bench run --isolate`` (``evaluate(..., isolate=True)`` in the API) builds the agent *inside*
a child process, never in the evaluator's: a plug-in's code (its import, its constructor, its
``act_batch``) runs only there. The child gets, over a pipe, exactly what the batched view shows
(the current cells' patches or vectors, the goals, positions, steps, masks, its own past
actions, its random streams) and sends back actions. The evaluator keeps the manifest, the
episodes, the embedding cache and the salt.

Sandboxes, strongest first:

* ``bwrap`` (bubblewrap, Debian package ``bubblewrap``): new user, mount, PID, network, IPC and
  UTS namespaces; a read-only view of the system folders, the Python installation, ``sys.path``
  and the agent's own files; a private, empty ``/tmp``; no data home, no manifest, no network.
* ``unshare`` (util-linux): the same view built with Linux namespaces by hand (a fresh root on a
  tmpfs, read-only bind mounts, ``chroot``).
* ``process``: a plain child process with a private temporary folder as its home and data home.
  It can still read every file the user can and reach the network: a named, weaker mode that
  results label as such.

``auto`` (what ``--isolate`` alone means) takes ``bwrap`` where it works, else ``unshare``, and
refuses with a message naming both where neither does; ``process`` is never chosen silently.

The wire format is JSON headers and raw numpy buffers of a fixed set of dtypes, never pickle, so
that a hostile child cannot run code in the evaluator by what it sends.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import shutil
import struct
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from agl_bench.core.errors import AglError

#: The sandboxes, strongest first (``auto`` takes the first that works).
SANDBOXES = ("bwrap", "unshare")
#: Every value of ``--isolate``: ``auto`` (the strongest sandbox here), a sandbox, ``process``.
MODES = ("auto", *SANDBOXES, "process")
#: What results record for an evaluation in the evaluator's own process.
IN_PROCESS = "none"

_DTYPES = frozenset(["bool", "uint8", "int32", "int64", "uint64", "float16", "float32", "float64"])
_HEADER_MAX = 64 << 20  # a header (JSON) is small; texts of a chunk's goals at most
_ARRAY_MAX = 32 << 30  # one array; a chunk's patches are at most a few GiB
_SYSTEM = ("/usr", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32", "/etc")
_ENV_KEEP = (
    "PATH",
    "LANG",
    "LC_ALL",
    "LC_CTYPE",
    "PYTHONPATH",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "CUDA_VISIBLE_DEVICES",
    "TOKENIZERS_PARALLELISM",
    "HF_HUB_OFFLINE",
    "TRANSFORMERS_OFFLINE",
)


class IsolationError(AglError):
    """The isolated agent could not be started, or failed, or broke the protocol."""


class PrivilegedAgentError(IsolationError):
    """A privileged agent was asked to run isolated: it reads the goal by design."""


# == Wire format =================================================================================


def _read_exact(stream: BinaryIO, n: int) -> bytearray:
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        k = stream.readinto(view[got:])  # type: ignore[attr-defined]
        if not k:
            raise EOFError("the other side closed the pipe")
        got += k
    return buf


def send(stream: BinaryIO, header: dict[str, Any], arrays: Sequence[np.ndarray] = ()) -> None:
    """One message: an 8-byte length, a JSON header naming each array's dtype and shape, then
    the arrays' raw bytes."""
    arrays = [np.ascontiguousarray(a) for a in arrays]
    for a in arrays:
        if a.dtype.name not in _DTYPES:
            raise IsolationError(f"cannot send an array of dtype {a.dtype}")
    meta = [{"dtype": a.dtype.name, "shape": list(a.shape)} for a in arrays]
    head = json.dumps({"h": header, "a": meta}, separators=(",", ":")).encode("utf-8")
    stream.write(struct.pack("<Q", len(head)))
    stream.write(head)
    for a in arrays:
        if a.nbytes:
            stream.write(a.data.cast("B"))
    stream.flush()


def receive(stream: BinaryIO) -> tuple[dict[str, Any], list[np.ndarray]]:
    """The next message (see :func:`send`); a malformed one raises :class:`IsolationError`."""
    (size,) = struct.unpack("<Q", bytes(_read_exact(stream, 8)))
    if size > _HEADER_MAX:
        raise IsolationError(f"a message header of {size} bytes is over the {_HEADER_MAX} limit")
    try:
        doc = json.loads(bytes(_read_exact(stream, size)).decode("utf-8"))
        header, meta = doc["h"], doc["a"]
        if not isinstance(header, dict) or not isinstance(meta, list):
            raise TypeError("header or array list of the wrong type")
    except (ValueError, KeyError, TypeError) as exc:
        raise IsolationError(f"a malformed message header: {exc}") from None
    arrays = []
    for m in meta:
        try:
            dtype = np.dtype(str(m["dtype"]))
            shape = tuple(int(s) for s in m["shape"])
        except (KeyError, TypeError, ValueError) as exc:
            raise IsolationError(f"a malformed array description {m!r}: {exc}") from None
        if dtype.name not in _DTYPES or any(s < 0 for s in shape):
            raise IsolationError(f"an array of dtype {dtype} and shape {shape} is not accepted")
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if nbytes > _ARRAY_MAX:
            raise IsolationError(f"an array of {nbytes} bytes is over the {_ARRAY_MAX} limit")
        raw = _read_exact(stream, nbytes) if nbytes else bytearray()
        arrays.append(np.frombuffer(raw, dtype=dtype).reshape(shape))
    return header, arrays


Handler = Callable[[dict[str, Any], list[np.ndarray]], tuple[dict[str, Any], list[np.ndarray]]]


class Channel:
    """Calls in both directions over one pair of pipes: while a call waits for its reply, the
    other side's calls (``handler``) are served, so a call may nest others."""

    def __init__(
        self,
        reader: BinaryIO,
        writer: BinaryIO,
        handler: Handler,
        catch: tuple[type[BaseException], ...] = (AglError, ValueError, TypeError, KeyError),
    ) -> None:
        self.reader, self.writer, self.handler, self.catch = reader, writer, handler, catch

    def call(
        self, op: str, header: dict[str, Any] | None = None, arrays: Sequence[np.ndarray] = ()
    ) -> tuple[dict[str, Any], list[np.ndarray]]:
        send(self.writer, {"kind": "call", "op": op, **(header or {})}, arrays)
        while True:
            h, a = receive(self.reader)
            if h.get("kind") == "reply":
                if "error" in h:
                    raise IsolationError(str(h["error"]))
                return h, a
            if h.get("kind") != "call":
                raise IsolationError(f"a message that is neither a call nor a reply: {h!r}")
            self.serve(h, a)

    def serve(self, header: dict[str, Any], arrays: list[np.ndarray]) -> None:
        """Answer one call of the other side."""
        try:
            h, a = self.handler(header, arrays)
        except self.catch as exc:
            send(self.writer, {"kind": "reply", "error": f"{type(exc).__name__}: {exc}"})
            return
        send(self.writer, {"kind": "reply", **h}, a)


# == The sandbox ================================================================================


def _exists(path: str | Path) -> bool:
    with contextlib.suppress(OSError):
        return os.path.lexists(path)
    return False


def _python_paths() -> list[Path]:
    """What the child's Python needs: its installation, ``sys.path`` and agl-bench's packages."""
    import agl_bench

    out = {
        Path(sys.prefix),
        Path(sys.base_prefix),
        Path(sys.exec_prefix),
        Path(os.path.realpath(sys.executable)).parent.parent,
    }
    for entry in sys.path:
        if entry and os.path.isabs(entry) and _exists(entry):
            out.add(Path(entry))
    out.add(Path(agl_bench.__file__ or "").resolve().parent.parent)
    # Never the temporary folder itself (the child's is private and empty) or the root.
    private = {Path("/"), Path(tempfile.gettempdir()).resolve(), Path("/tmp")}
    return sorted(p for p in out if p.resolve() not in private)


def _own_files(kwargs: dict[str, Any] | None) -> list[Path]:
    """Files and folders the agent's arguments name (its checkpoint, its model zip)."""
    out = []
    for value in (kwargs or {}).values():
        if isinstance(value, (str, os.PathLike)) and str(value).strip():
            path = Path(os.fspath(value)).expanduser()
            for candidate in (path, path.with_suffix(path.suffix + ".zip")):
                if candidate.exists():
                    out.append(candidate.resolve())
    return out


def _hidden(manifest: Any = None, extra: Iterable[str | Path] = ()) -> list[Path]:
    """What the child must not see even where a bound folder holds it: the data home, the
    manifest's folder and the embedding cache."""
    from agl_bench.data.cache import cache_root
    from agl_bench.data.datasets import data_home

    out = [Path(data_home()).expanduser(), Path(cache_root())]
    folder = getattr(manifest, "path", None)
    if folder is not None:
        out.append(Path(folder))
    out.extend(Path(p) for p in extra)
    return [p.resolve() for p in out if _exists(p)]


def works(sandbox: str) -> bool:
    """Whether ``sandbox`` can start a process here (a real, tiny start, not just a look-up)."""
    try:
        command = _wrap(sandbox, ["/bin/true"], binds=[], hidden=[], root=None)
        proc = subprocess.run(command, capture_output=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError, IsolationError):
        return False
    return proc.returncode == 0


def choose(mode: str | bool | None) -> str:
    """The isolation mode to run: ``none`` for no isolation, else a sandbox or ``process``.

    ``True`` and ``auto`` take the strongest sandbox that works; where none does they raise an
    :class:`IsolationError` naming both (``process`` runs only when asked for by name).
    """
    if mode is None or mode is False or mode == IN_PROCESS:
        return IN_PROCESS
    if mode is True:
        mode = "auto"
    if mode not in MODES:
        raise IsolationError(f"--isolate takes one of {', '.join(MODES)}; got {mode!r}")
    if mode == "process":
        return "process"
    wanted = SANDBOXES if mode == "auto" else (str(mode),)
    for sandbox in wanted:
        if shutil.which(sandbox) and works(sandbox):
            return sandbox
    raise IsolationError(
        f"no sandbox works here for --isolate {mode}: bubblewrap (`bwrap`, Debian package "
        "`bubblewrap`) "
        + ("is not installed" if not shutil.which("bwrap") else "cannot start a namespace")
        + " and `unshare` (util-linux, unprivileged user namespaces) "
        + ("is not installed" if not shutil.which("unshare") else "cannot start a namespace")
        + "; install bubblewrap or allow user namespaces (sysctl "
        "kernel.unprivileged_userns_clone=1), or run `--isolate process`, a plain child process "
        "that results label as unsandboxed"
    )


def _wrap(
    sandbox: str,
    command: list[str],
    binds: Sequence[Path],
    hidden: Sequence[Path],
    root: Path | None,
) -> list[str]:
    """``command`` wrapped in ``sandbox``; ``binds`` read-only, ``hidden`` replaced by empty
    folders, ``/tmp`` private; ``root`` is the (empty) folder the ``unshare`` view is built in."""
    env = ["HOME=/tmp/home", "TMPDIR=/tmp", "AGL_BENCH_HOME=/tmp/agl-bench-home"]
    if sandbox == "bwrap":
        out = ["bwrap", "--unshare-all", "--die-with-parent", "--new-session"]
        out += ["--cap-drop", "ALL"]
        for d in _SYSTEM:
            if os.path.islink(d):
                out += ["--symlink", os.readlink(d), d]
            elif os.path.isdir(d):
                out += ["--ro-bind", d, d]
        out += ["--proc", "/proc", "--dev", "/dev", "--tmpfs", "/tmp"]
        for p in binds:
            out += ["--ro-bind", str(p), str(p)]
        for p in hidden:
            if any(p == b or b in p.parents for b in binds):
                out += ["--tmpfs", str(p)]
        for pair in env:
            key, _, value = pair.partition("=")
            out += ["--setenv", key, value]
        return [*out, "--chdir", "/tmp", "--", *command]
    if sandbox == "unshare":
        r = shlex.quote(str(root or tempfile.mkdtemp(prefix="agl-isolate-")))
        lines = ["set -e", f"R={r}", 'mount -t tmpfs -o mode=755 tmpfs "$R"']
        for d in _SYSTEM:
            q = shlex.quote(d)
            if os.path.islink(d):
                lines.append(f'ln -s {shlex.quote(os.readlink(d))} "$R"{q}')
            elif os.path.isdir(d):
                lines.append(f'mkdir -p "$R"{q}; mount --rbind {q} "$R"{q}')
                lines.append(f'mount -o remount,bind,ro "$R"{q}')
        lines += ['mkdir -p "$R/tmp" "$R/proc" "$R/dev"', 'mount -t tmpfs tmpfs "$R/tmp"']
        for p in binds:
            q = shlex.quote(str(p))
            kind = "mkdir -p" if p.is_dir() else 'mkdir -p "$(dirname "$R"' + q + ')"; touch'
            lines.append(f'{kind} "$R"{q}; mount --bind {q} "$R"{q}')
            lines.append(f'mount -o remount,bind,ro "$R"{q}')
        for p in hidden:
            if any(p == b or b in p.parents for b in binds) and p.is_dir():
                lines.append(f'mount -t tmpfs tmpfs "$R"{shlex.quote(str(p))}')
        lines += [
            'mount -t proc proc "$R/proc"',
            'mount --rbind /dev "$R/dev"',
            'mount -t tmpfs tmpfs "$R/dev/shm" 2>/dev/null || true',
            'mkdir -p "$R/tmp/home" "$R/tmp/agl-bench-home"',
            "cd /",
            'exec chroot "$R" /usr/bin/env -C /tmp '
            + " ".join(shlex.quote(e) for e in env)
            + ' "$@"',
        ]
        script = "\n".join(lines)
        out = ["unshare", "--user", "--map-root-user", "--net", "--mount", "--pid", "--fork"]
        out += ["--kill-child", "--ipc", "--uts"]
        return [*out, "/bin/sh", "-c", script, "agl-isolate", *command]
    raise IsolationError(f"unknown sandbox {sandbox!r}")


def _child_env(private: Path | None) -> dict[str, str]:
    env = {k: os.environ[k] for k in _ENV_KEEP if k in os.environ}
    if private is not None:  # process mode: a private home and data home, nothing else
        env.update(
            HOME=str(private / "home"),
            TMPDIR=str(private),
            AGL_BENCH_HOME=str(private / "agl-bench-home"),
        )
    return env


# == The evaluator's side ========================================================================


class _Encoder:
    """What the evaluator knows of the child's encoder: its id, dimension and build spec.
    ``encode`` asks the child to encode the agent's own observations (the ``observed`` path)."""

    def __init__(self, channel: Channel, key: str, info: dict[str, Any]) -> None:
        self._channel, self._key = channel, key
        self.encoder_id = str(info["encoder_id"])
        self.dim = int(info["dim"])
        build = info.get("build_args")
        if isinstance(build, dict):
            self.build_args = dict(build)

    def encode(self, items: Any, modality: str) -> np.ndarray:
        header = {"key": self._key, "modality": modality}
        if isinstance(items, list):
            _, a = self._channel.call("encode", {**header, "texts": [str(t) for t in items]})
        else:
            _, a = self._channel.call("encode", header, [np.asarray(items)])
        if len(a) != 1:
            raise IsolationError("the isolated agent's encoder answered without vectors")
        return a[0]


_VIEW_ARRAYS = ("positions", "steps", "active", "action_mask", "last_actions", "actions")


class IsolatedAgent:
    """A batched agent whose real agent runs in a sandboxed child (see the module doc).

    Args:
        name: The registry name of the agent (built in the child with ``kwargs``).
        kwargs: Its constructor arguments (JSON).
        mode: ``auto``, ``bwrap``, ``unshare`` or ``process`` (:func:`choose`).
        manifest: The manifest the run evaluates (its folder is hidden from the child).
    """

    def __init__(
        self,
        name: str,
        kwargs: dict[str, Any] | None = None,
        mode: str | bool = "auto",
        manifest: Any = None,
    ) -> None:
        self.isolation = choose(mode)
        if self.isolation == IN_PROCESS:
            raise IsolationError("IsolatedAgent needs an isolation mode, not 'none'")
        self._view: Any = None
        self._encoders: dict[str, _Encoder] = {}
        self._private = Path(tempfile.mkdtemp(prefix="agl-isolate-"))
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (closed by close())
        parent_r, child_w = os.pipe()
        child_r, parent_w = os.pipe()
        command = [sys.executable, "-m", "agl_bench.run.isolation", str(child_r), str(child_w)]
        if self.isolation == "process":
            private: Path | None = self._private
            cwd: str | None = str(self._private)
        else:
            hidden = _hidden(manifest)
            own = _own_files(kwargs)
            for path in own:  # an argument naming the data home would bind it back in
                inside = [h for h in hidden if path == h or h in path.parents or path in h.parents]
                if inside:
                    shutil.rmtree(self._private, ignore_errors=True)
                    raise IsolationError(
                        f"the agent's argument {path} is (or holds, or lies in) {inside[0]}, "
                        "which the sandbox hides from the agent (the data home, the embedding "
                        "cache or the manifest); copy the agent's files elsewhere"
                    )
            binds = [*_python_paths(), *own]
            command = _wrap(self.isolation, command, binds, hidden, self._private)
            private, cwd = None, None
        try:
            self._proc = subprocess.Popen(
                command,
                pass_fds=(child_r, child_w),
                stdin=subprocess.DEVNULL,
                stdout=self._stderr,
                stderr=self._stderr,
                env=_child_env(private),
                cwd=cwd,
            )
        except OSError as exc:
            raise IsolationError(f"cannot start the isolated agent ({command[0]}): {exc}") from exc
        finally:
            os.close(child_r)
            os.close(child_w)
        self._channel = Channel(
            os.fdopen(parent_r, "rb", buffering=0),
            os.fdopen(parent_w, "wb", buffering=1 << 20),
            self._serve,
        )
        hello = self._call("hello", {"agent": name, "kwargs": kwargs or {}})[0]
        self.name = str(hello.get("name") or name)
        self.privileged = bool(hello.get("privileged"))
        self.stochastic = bool(hello.get("stochastic", True))
        self.batched = bool(hello.get("batched"))
        #: Which parts of the agent protocol the plug-in lacks (defaults filled in), as the
        #: agent checker's ``interface`` check reports them.
        self.defaults = [str(x) for x in hello.get("defaults") or []]
        #: Drive the agent's own gym path (``reset``/``act``, one episode per batch) rather
        #: than its batched one: the agent checker's batched-equals-gym check.
        self.gym_path = False
        modalities = hello.get("modalities")
        if modalities is not None:
            self.modalities = tuple(str(m) for m in modalities)
        self.eval_batch_size = int(hello.get("eval_batch_size") or 1 << 16) if self.batched else 1
        # What the agent loaded (its checkpoint folder, hashed into the results by the parent).
        self.loads_checkpoint = hello.get("loads_checkpoint") is True
        folder = hello.get("checkpoint_folder")
        self.checkpoint_folder = Path(folder) if isinstance(folder, str) else None
        if self.privileged:
            self.close()
            raise PrivilegedAgentError(
                f"agent {self.name!r} is privileged (it reads the goal's position): isolation "
                "has nothing to keep from it; run it without --isolate"
            )

    # -- agent protocol ----------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """The agent's own settings (asked of the child: many are known only after setup)."""
        config = self._call("config", {})[0].get("config")
        return {**(config if isinstance(config, dict) else {}), "isolation": self.isolation}

    def setup(self, spec: Any) -> None:
        self._call(
            "setup",
            {
                "grid": [spec.grid.rows, spec.grid.cols],
                "budget": spec.budget,
                "modality": spec.modality,
                "patch_shape": list(spec.patch_shape),
                "distances": list(spec.distances),
                "privileged": bool(spec.privileged),
                "track": spec.track,
            },
        )

    def reset(self, observation: Any, info: Any, seed: int) -> None:
        raise IsolationError("an isolated agent runs on the batched path (mode 'batched')")

    def act(self, observation: Any, info: Any) -> int:
        raise IsolationError("an isolated agent runs on the batched path (mode 'batched')")

    def reset_batch(self, batch: Any, seed: int) -> None:
        self._view = batch
        keys, count = batch.rng.state()
        if self.gym_path and batch.n != 1:
            raise IsolationError("the isolated agent's gym path runs one episode per batch")
        self._call(
            "reset",
            {"seed": int(seed), "count": count, "n": int(batch.n), "gym": self.gym_path},
            [keys, *(getattr(batch, k) for k in _VIEW_ARRAYS)],
        )

    def act_batch(self, batch: Any) -> np.ndarray:
        self._view = batch
        _, arrays = self._call("act", {}, [getattr(batch, k) for k in _VIEW_ARRAYS])
        if len(arrays) != 1 or arrays[0].shape != (batch.n,):
            raise IsolationError(f"the isolated agent sent no ({batch.n},) array of actions")
        return arrays[0].astype(np.int64)

    # -- the child's requests ----------------------------------------------------------------
    def _serve(
        self, header: dict[str, Any], arrays: list[np.ndarray]
    ) -> tuple[dict[str, Any], list[np.ndarray]]:
        view, op = self._view, header.get("op")
        if view is None:
            raise IsolationError(f"the isolated agent asked for {op!r} outside an episode")
        if op == "patches":
            return {}, [view.patches()]
        if op == "goals":
            goals = view.goals()
            return ({"texts": list(goals)}, []) if isinstance(goals, list) else ({}, [goals])
        if op in ("patch_vectors", "goal_vectors"):
            key = str(header["key"])
            if key not in self._encoders:
                self._encoders[key] = _Encoder(self._channel, key, dict(header["encoder"]))
            encoder = self._encoders[key]
            method = view.patch_vectors if op == "patch_vectors" else view.goal_vectors
            return {}, [np.asarray(method(encoder), dtype=np.float32)]
        raise IsolationError(f"the isolated agent asked for {op!r}, which is not an observation")

    def _call(
        self, op: str, header: dict[str, Any], arrays: Sequence[np.ndarray] = ()
    ) -> tuple[dict[str, Any], list[np.ndarray]]:
        try:
            return self._channel.call(op, header, arrays)
        except (EOFError, BrokenPipeError, OSError) as exc:
            raise IsolationError(
                f"the isolated agent ({self.isolation}) stopped during {op!r}: {exc}; its "
                f"output ends with:\n{self._tail()}"
            ) from None
        except IsolationError as exc:
            raise IsolationError(f"the isolated agent failed during {op!r}: {exc}") from None

    def _tail(self, limit: int = 4000) -> str:
        with contextlib.suppress(OSError, ValueError):
            self._stderr.seek(0)
            return self._stderr.read().decode("utf-8", "replace")[-limit:] or "(nothing)"
        return "(unreadable)"

    def close(self) -> None:
        """Stop the child and remove its private folder."""
        proc = getattr(self, "_proc", None)
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(OSError, ValueError, IsolationError, EOFError):
                send(self._channel.writer, {"kind": "call", "op": "bye"})
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for stream in (getattr(self, "_channel", None),):
            if stream is not None:
                with contextlib.suppress(OSError, ValueError):
                    stream.reader.close()
                    stream.writer.close()
        with contextlib.suppress(OSError):
            self._stderr.close()
        shutil.rmtree(self._private, ignore_errors=True)

    def __enter__(self) -> IsolatedAgent:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


# == The child's side ============================================================================


class _RemoteSource:
    """The child's view source: every observation is asked of the evaluator."""

    def __init__(self, child: _Child) -> None:
        self.child = child

    def patches(self, positions: np.ndarray) -> np.ndarray:
        return self.child.channel.call("patches")[1][0]

    def goals(self) -> np.ndarray | list[str]:
        h, a = self.child.channel.call("goals")
        return [str(t) for t in h["texts"]] if "texts" in h else a[0]

    def _vectors(self, op: str, cache: Any) -> np.ndarray:
        encoder = getattr(cache, "encoder", None) or cache
        key = self.child.encoder_key(encoder)
        info = {"encoder_id": str(encoder.encoder_id), "dim": int(encoder.dim)}
        build = getattr(encoder, "build_args", None)
        if isinstance(build, dict):
            info["build_args"] = {k: v for k, v in build.items() if _plain(v)}
        return self.child.channel.call(op, {"key": key, "encoder": info})[1][0]

    def patch_vectors(self, cache: Any, positions: np.ndarray) -> np.ndarray:
        return self._vectors("patch_vectors", cache)

    def goal_vectors(self, cache: Any) -> np.ndarray:
        return self._vectors("goal_vectors", cache)


def _plain(value: Any) -> bool:
    return value is None or isinstance(value, (str, int, float, bool))


class _GymAdapter:
    """A gym-style agent (``reset`` / ``act``) driven through batches of one episode."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent

    def _obs(self, batch: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        position = batch.positions[0]
        goals = batch.goals()
        step = int(batch.steps[0])
        obs = {
            "patch": batch.patches()[0],
            "goal": goals[0],
            "position": np.array(position, dtype=np.int64),
            "step": step,
        }
        pos = (int(position[0]), int(position[1]))
        info = {"action_mask": batch.action_mask[0].copy(), "step": step, "position": pos}
        return obs, info

    def reset_batch(self, batch: Any, seed: int) -> None:
        if batch.n != 1:
            raise IsolationError("a gym-style agent runs one episode at a time")
        obs, info = self._obs(batch)
        seeds, _ = batch.rng.state()
        self.agent.reset(obs, info, int(seeds[0]))

    def act_batch(self, batch: Any) -> np.ndarray:
        obs, info = self._obs(batch)
        return np.array([int(self.agent.act(obs, info))], dtype=np.int64)


class _Child:
    """The child process: builds the agent and answers the evaluator's calls."""

    def __init__(self, reader: BinaryIO, writer: BinaryIO) -> None:
        # Whatever the agent raises goes back to the evaluator as the call's error.
        self.channel = Channel(reader, writer, self.handle, catch=(Exception,))
        self.agent: Any = None
        self.driver: Any = None
        self.spec: Any = None
        self.arrays: dict[str, np.ndarray] = {}
        self.view: Any = None
        self._encoders: dict[int, Any] = {}
        self._keys: dict[str, Any] = {}

    def encoder_key(self, encoder: Any) -> str:
        key = str(len(self._keys)) if id(encoder) not in self._encoders else ""
        if id(encoder) not in self._encoders:
            self._encoders[id(encoder)] = key
            self._keys[key] = encoder
        return str(self._encoders[id(encoder)])

    def handle(
        self, header: dict[str, Any], arrays: list[np.ndarray]
    ) -> tuple[dict[str, Any], list[np.ndarray]]:
        op = header.get("op")
        if op == "hello":
            return self.hello(str(header["agent"]), dict(header.get("kwargs") or {})), []
        if op == "setup":
            return self.setup(header), []
        if op == "reset":
            return self.reset(header, arrays), []
        if op == "act":
            return self.act(arrays)
        if op == "encode":
            return self.encode(header, arrays)
        if op == "config":
            agent = self.agent
            config = agent.config() if callable(getattr(agent, "config", None)) else {}
            return {"config": json.loads(json.dumps(config, default=str))}, []
        raise IsolationError(f"unknown call {op!r}")

    def hello(self, name: str, kwargs: dict[str, Any]) -> dict[str, Any]:
        from agl_bench.agent_api.base import supports_batch
        from agl_bench.agent_api.registry import make_agent

        self.agent = make_agent(name, **kwargs)
        batched = supports_batch(self.agent)
        self.batched = batched
        self.driver = self.agent if batched else _GymAdapter(self.agent)
        protocol = ("name", "privileged", "stochastic", "setup", "reset")
        inner = getattr(self.agent, "inner", self.agent)  # a minimal plug-in, wrapped
        defaults = [a for a in protocol if not hasattr(inner, a)]
        from agl_bench.run.agent_record import loaded_checkpoint

        loads, folder = loaded_checkpoint(self.agent)
        modalities = getattr(self.agent, "modalities", None)
        return {
            "name": str(getattr(self.agent, "name", name)),
            "privileged": bool(getattr(self.agent, "privileged", False)),
            "stochastic": bool(getattr(self.agent, "stochastic", True)),
            "batched": batched,
            "eval_batch_size": getattr(self.agent, "eval_batch_size", None),
            "modalities": list(modalities) if modalities is not None else None,
            "loads_checkpoint": loads,
            "checkpoint_folder": None if folder is None else str(folder),
            "defaults": defaults,
        }

    def setup(self, header: dict[str, Any]) -> dict[str, Any]:
        from agl_bench.agent_api.base import TaskSpec
        from agl_bench.core.protocol import Grid

        rows, cols = (int(x) for x in header["grid"])
        h, w, c = (int(x) for x in header["patch_shape"])
        self.spec = TaskSpec(
            Grid(rows, cols),
            int(header["budget"]),
            str(header["modality"]),
            (h, w, c),
            tuple(int(x) for x in header["distances"]),
            bool(header["privileged"]),
            str(header["track"]),
        )
        self.agent.setup(self.spec)
        return {}

    def reset(self, header: dict[str, Any], arrays: list[np.ndarray]) -> dict[str, Any]:
        from agl_bench.agent_api.base import BatchView, EpisodeRandom

        keys, *state = arrays
        self.arrays = {k: np.array(a) for k, a in zip(_VIEW_ARRAYS, state, strict=True)}
        rng = EpisodeRandom.from_state(keys, int(header["count"]))
        spec = self.spec
        self.view = BatchView(
            _RemoteSource(self), spec.grid, spec.budget, spec.modality, self.arrays, rng
        )
        gym = bool(header.get("gym"))
        self.driver = _GymAdapter(self.agent) if gym or not self.batched else self.agent
        self.driver.reset_batch(self.view, int(header["seed"]))
        return {}

    def act(self, arrays: list[np.ndarray]) -> tuple[dict[str, Any], list[np.ndarray]]:
        for key, a in zip(_VIEW_ARRAYS, arrays, strict=True):
            self.arrays[key][...] = a
        actions = np.asarray(self.driver.act_batch(self.view)).reshape(-1).astype(np.int64)
        return {}, [actions]

    def encode(
        self, header: dict[str, Any], arrays: list[np.ndarray]
    ) -> tuple[dict[str, Any], list[np.ndarray]]:
        encoder = self._keys[str(header["key"])]
        items: Any = header["texts"] if "texts" in header else arrays[0]
        out = np.asarray(encoder.encode(items, str(header["modality"])), dtype=np.float32)
        return {}, [out]

    def run(self) -> int:
        while True:
            try:
                header, arrays = receive(self.channel.reader)
            except EOFError:
                return 0
            if header.get("op") == "bye":
                return 0
            self.channel.serve(header, arrays)


def _child_main(argv: list[str]) -> int:
    reader = os.fdopen(int(argv[0]), "rb", buffering=0)
    writer = os.fdopen(int(argv[1]), "wb", buffering=1 << 20)
    return _Child(reader, writer).run()


if __name__ == "__main__":  # the child: python -m agl_bench.run.isolation READ_FD WRITE_FD
    sys.exit(_child_main(sys.argv[1:]))
