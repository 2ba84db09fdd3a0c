"""Joining a Ray cluster, and what every Ray worker of agl-bench needs from the driver.

Nothing here imports Ray at module level; :func:`require_ray` does, with the pip command in the
error when it is missing.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from typing import Any, TypeVar

from agl_bench.core.errors import AglError, DependencyError

PIP_RAY = 'pip install "agl-bench[ray]"'
BACKENDS = ("local", "ray")
#: Seconds the reachability probe of ``--address`` waits before it gives up.
CONNECT_TIMEOUT_S = 5.0
#: Retries of a task whose worker died (Ray re-runs it on another worker).
DEFAULT_RETRIES = 3

T = TypeVar("T")


def load_checked_manifest(path: str, sha256: str, whose: str = "the driver's") -> Any:
    """The manifest at ``path`` on this node, refused unless it is the one the run was planned
    on (``sha256``; ``whose``: who planned it, for the message)."""
    from agl_bench.data.manifest import load_manifest

    manifest = load_manifest(path)
    if manifest.sha256 != sha256:
        raise AglError(
            f"the manifest at {path} on this node has sha256 {manifest.sha256[:12]}, {whose} "
            f"{sha256[:12]}; give every node the same manifest (a shared folder, or a copy at "
            f"the same path)"
        )
    return manifest


def check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise AglError(f"backend must be 'local' or 'ray', got backend={backend!r}")
    return backend


def require_ray() -> Any:
    """The ``ray`` module, or :class:`DependencyError` naming the extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise DependencyError(
            f"--backend ray needs the Python package 'ray', which cannot be imported ({exc}); "
            f"install it with: {PIP_RAY}"
        ) from None
    return ray


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a ``HOST:PORT`` or ``ray://HOST:PORT`` address; None for ``auto``."""
    text = address.strip()
    if text in ("", "auto", "local"):
        return None
    for prefix in ("ray://", "http://", "https://"):
        if text.startswith(prefix):
            text = text[len(prefix) :]
    text = text.split("/", 1)[0]
    host, sep, port = text.rpartition(":")
    if not sep:
        raise AglError(
            f"--address {address!r} is not HOST:PORT (e.g. 10.0.0.5:6379, or ray://10.0.0.5:10001)"
        )
    try:
        number = int(port)
    except ValueError:
        raise AglError(f"--address {address!r}: port {port!r} is not a number") from None
    return host.strip("[]"), number


def probe(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Fail within ``timeout`` seconds, naming ``address``, when nothing listens there.

    ``ray.init`` itself keeps retrying an unreachable address for tens of seconds; a plain TCP
    connection answers at once (refused) or after ``timeout`` (unroutable).
    """
    where = _host_port(address)
    if where is None:
        return
    try:
        with socket.create_connection(where, timeout=timeout) as conn:
            speaks = _speaks_http2(conn, timeout)
    except OSError as exc:
        reason = "timed out" if isinstance(exc, socket.timeout) else (exc.strerror or str(exc))
        raise AglError(
            f"cannot reach the Ray cluster at {address} ({reason} after at most {timeout:g} s); "
            f"start its head with `ray start --head --port {where[1]}` there, check the "
            f"address, or drop --address to start a local cluster"
        ) from None
    if not speaks:
        # Ray's GCS and client server speak gRPC (HTTP/2); ray.init would retry something
        # else (a web server, a proxy speaking HTTP/1) for minutes.
        raise AglError(
            f"something answers at {address}, but not a Ray cluster (no gRPC / HTTP/2 reply "
            f"within {timeout:g} s); check the port (a head listens on 6379 by default, its "
            f"client server on 10001 for ray://), or drop --address to start a local cluster"
        )


#: The HTTP/2 connection preface and an empty SETTINGS frame (RFC 9113, section 3.4).
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _speaks_http2(conn: socket.socket, timeout: float) -> bool:
    """Whether the server on ``conn`` answers the HTTP/2 preface with a frame header whose type
    is SETTINGS (4), as every gRPC server does first."""
    conn.settimeout(timeout)
    try:
        conn.sendall(_H2_PREFACE)
        head = b""
        while len(head) < 9:
            chunk = conn.recv(9 - len(head))
            if not chunk:
                return False
            head += chunk
    except OSError:
        return False
    return head[3] == 0x04


def connect(address: str | None = None) -> Any:
    """Join the Ray cluster at ``address``, or start / join a local one (``address=None``).

    An already initialised Ray (a test-suite's cluster, a notebook's) is used as it is. With
    ``address=None`` Ray joins a cluster started on this machine with ``ray start`` (or the one
    in ``RAY_ADDRESS``) and otherwise starts a local one with every core.
    """
    ray = require_ray()
    if ray.is_initialized():
        return ray
    target = address or os.environ.get("RAY_ADDRESS") or None
    settings: dict[str, str] = {}
    if target:
        probe(target)
        # Something may answer TCP there without being Ray; Ray would then retry for ~20 s.
        settings = {
            "RAY_gcs_server_port_wait_time_s": str(int(CONNECT_TIMEOUT_S)),
            "RAY_BACKEND_LOG_LEVEL": "error",
        }
    try:
        # Joining an address: hold the core's retry lines (a local start spawns the cluster's
        # processes, which must not inherit a held descriptor).
        held = _core_logs_held() if target else nullcontext()
        with _env_defaults(settings), held:
            ray.init(
                address=target,
                include_dashboard=False,
                logging_level="warning",
                log_to_driver=False,
                configure_logging=True,
            )
    except (ConnectionError, RuntimeError) as exc:
        raise AglError(
            f"cannot join the Ray cluster at {target}: {exc}; is a Ray head running there "
            f"(`ray start --head`)? Check the address, or drop --address to start a local cluster"
        ) from None
    return ray


@contextmanager
def _env_defaults(values: dict[str, str]) -> Iterator[None]:
    """Set the variables of ``values`` the user has not set, for the block only."""
    added = [k for k in values if k not in os.environ]
    for k in added:
        os.environ[k] = values[k]
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextmanager
def _core_logs_held() -> Iterator[None]:
    """Hold what Ray's C++ core writes to the terminal while joining (``gcs_client.cc: Failed to
    get cluster ID ...``, once a second while it retries; no log level reaches the driver's GCS
    client) in a temporary file, off the terminal; ``agl-bench --debug`` (``AGL_BENCH_DEBUG=1``)
    leaves them there. Python's own messages still reach ``sys.stderr`` after the join."""
    import tempfile

    if os.environ.get("AGL_BENCH_DEBUG"):
        yield
        return
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real fd 2 (a notebook): nothing to hold
        yield
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def cluster_cpus(ray: Any) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def cluster_gpus(ray: Any) -> int:
    return int(ray.cluster_resources().get("GPU", 0))


def worker_env() -> dict[str, str]:
    """The driver's ``AGL_BENCH_*`` variables (the data home, above all), for the workers.

    Ray workers inherit the environment of the process that started the cluster, not the
    driver's current one, so each task sets these itself (:func:`applied_env`).
    """
    return {k: v for k, v in os.environ.items() if k.startswith("AGL_BENCH_")}


@contextmanager
def applied_env(env: dict[str, str]) -> Iterator[None]:
    """Set ``env`` in a worker for one task and restore what was there afterwards."""
    before = {k: os.environ.get(k) for k in env}
    stale = [k for k in os.environ if k.startswith("AGL_BENCH_") and k not in env]
    saved = {k: os.environ.pop(k) for k in stale}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        os.environ.update(saved)


def get(ray: Any, refs: Any) -> Any:
    """``ray.get`` that re-raises an :class:`AglError` raised inside a task as itself, and a
    worker lost beyond its retries as an :class:`AglError` saying so."""
    try:
        return ray.get(refs)
    except ray.exceptions.RayError as exc:
        raise unwrap(exc) from None


def unwrap(exc: BaseException) -> BaseException:
    """The :class:`AglError` behind a Ray error (its cause chain), or one describing it."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, AglError):
            return cause
        seen.add(id(cause))
        cause = getattr(cause, "cause", None) or cause.__cause__
    first = getattr(exc, "cause", None)
    if isinstance(first, BaseException) and first is not exc:
        return AglError(f"a Ray task failed: {type(first).__name__}: {first}")
    return AglError(
        f"the Ray cluster could not finish the job ({type(exc).__name__}: {exc}); a worker may "
        f"have died more often than its retries allow"
    )


def wait_all(ray: Any, refs: list[Any], on_done: Callable[[int, Any], None]) -> None:
    """Call ``on_done(i, value)`` for each of ``refs`` as it finishes (any order)."""
    where = {ref: i for i, ref in enumerate(refs)}
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            on_done(where[ref], get(ray, ref))
