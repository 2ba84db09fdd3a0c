"""How a build runs: the per-scene worker, its resume cache, ordered parallel streaming, and
what keeps an interrupted build from leaving anything behind.

* :class:`SceneJob` and :func:`run_job`: one scene's work, the same for every builder: read the
  source files, checksum them, look the scene up in the resume cache, else derive it;
* :class:`SceneCache`: finished per-scene outputs on disk, keyed by the source checksums and the
  build parameters, so that an interrupted build resumes and ends at the same manifest hash;
* :func:`stream_results`: scenes processed in order, in parallel, with a bounded number in flight
  so that memory does not grow with the number of scenes; workers die with their parent;
* :func:`build_lock`: one build of a manifest id at a time per folder; taking it removes what an
  earlier, killed build left (``.<id>.*.partial`` folders); :func:`sigterm_as_exit` lets a
  terminated build clean up like an interrupted one.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from agl_bench._version import __version__
from agl_bench.core.errors import AglError, ManifestError
from agl_bench.data.io import canonical_json, sha256_bytes
from agl_bench.dataset_builders._common import Scene, SceneError, SceneResult, skip

if TYPE_CHECKING:
    from agl_bench.data.manifest import ManifestWriter

#: Bumped whenever a worker's output for the same input and parameters changes.
CACHE_FORMAT = 2


# -- one scene -------------------------------------------------------------------------------------
Derive = Callable[["SceneJob", dict[str, bytes]], SceneResult]


@dataclass(frozen=True)
class SceneJob:
    """Everything a worker needs for one scene (picklable: ``derive`` is a module-level function).

    Attributes:
        builder: Builder name (part of the cache key).
        scene: The scene, its files relative to ``root``.
        root: The dataset root.
        params: Options that change the scene's output (part of the cache key).
        cache: Resume-cache folder, or None.
        resume: The cache held entries when the build started: look each scene up before
            deriving it (else derive while its checksums are computed, and only store it).
        derive: ``derive(job, blobs) -> SceneResult`` from the source bytes by role; raises
            :class:`SceneError` for a scene that cannot be used.
    """

    builder: str
    scene: Scene
    root: str
    params: dict[str, Any]
    cache: str | None
    resume: bool
    derive: Derive

    def name(self, role: str) -> str:
        """The file name (no folder) of one source, as skip reasons name it; its path in the
        source when another file of the scene has the same name (a map named as its image), so
        that a message never names one file twice."""
        path = Path(self.scene.files[role])
        twins = [r for r, p in self.scene.files.items() if r != role and Path(p).name == path.name]
        return path.as_posix() if twins else path.name


_THREADS: ThreadPoolExecutor | None = None


def threads() -> ThreadPoolExecutor:
    """This process's thread pool: checksums, a second decode and image encoding overlap with
    the main decode (hashlib, GDAL and Pillow release the GIL)."""
    global _THREADS
    if _THREADS is None:
        _THREADS = ThreadPoolExecutor(max_workers=3, thread_name_prefix="agl-scene")
    return _THREADS


def run_job(job: SceneJob) -> SceneResult:
    """Read, checksum, look up or derive one scene (runs in a worker process)."""
    scene = job.scene.scene
    blobs: dict[str, bytes] = {}
    for role, rel in job.scene.files.items():
        try:
            blobs[role] = (Path(job.root) / rel).read_bytes()
        except OSError as exc:
            return skip(scene, SceneError(f"{Path(rel).name} cannot be read", f"{rel}: {exc}"))
    digests = {role: threads().submit(sha256_bytes, data) for role, data in blobs.items()}

    def key_of() -> tuple[dict[str, str], str]:
        sources = {f"{scene}/{role}": digest.result() for role, digest in digests.items()}
        return sources, cache_key(job.builder, job.params, job.scene.info, *sorted(sources.items()))

    cache = SceneCache(Path(job.cache) if job.cache else None)
    if job.resume:
        _, key = key_of()
        hit = cache.get(key, scene)
        if hit is not None:
            return hit
    try:
        result = job.derive(job, blobs)
    except SceneError as exc:
        result = skip(scene, exc)
    result.sources, key = key_of()
    cache.put(key, result)
    return result


# -- resume cache ----------------------------------------------------------------------------------
def cache_key(builder: str, params: dict[str, Any], *parts: object) -> str:
    """The cache key of one scene: builder, parameters, source checksums, code versions."""
    doc = {
        "builder": builder,
        "cache_format": CACHE_FORMAT,
        "agl_bench": __version__,
        "params": params,
        "parts": [canonical_json(p) if isinstance(p, dict) else str(p) for p in parts],
    }
    return sha256_bytes(canonical_json(doc).encode("utf-8"))


@dataclass(frozen=True)
class SceneCache:
    """Finished per-scene outputs of one build, so that an interrupted build resumes.

    ``<key>.json`` is written last, after every payload file, so an entry whose JSON exists is
    complete; payloads are checked against the sha256 the JSON lists before use.

    Args:
        folder: Cache folder, or None for no cache.
    """

    folder: Path | None

    def get(self, key: str, scene: str) -> SceneResult | None:
        if self.folder is None:
            return None
        index = self.folder / f"{key}.json"
        try:
            doc = json.loads(index.read_text(encoding="utf-8"))
            files: dict[str, bytes] = {}
            for name, digest in doc["files"].items():
                data = (self.folder / f"{key}.{name}").read_bytes()
                if sha256_bytes(data) != digest:
                    return None
                files[name] = data
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return SceneResult(
            scene=scene,
            files=files,
            record=doc["record"],
            sources=doc["sources"],
            skipped=doc["skipped"],
            detail=doc.get("detail", ""),
            warnings=list(doc.get("warnings", [])),
            cached=True,
        )

    def put(self, key: str, result: SceneResult) -> None:
        if self.folder is None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        for name, data in result.files.items():
            _write_quick(self.folder / f"{key}.{name}", data)
        doc = {
            "files": {name: sha256_bytes(data) for name, data in result.files.items()},
            "record": result.record,
            "sources": result.sources,
            "skipped": result.skipped,
            "detail": result.detail,
            "warnings": result.warnings,
        }
        _write_quick(self.folder / f"{key}.json", canonical_json(doc).encode("utf-8"))

    def remove(self) -> None:
        """Delete the cache (and its ``.build-cache`` parent once empty)."""
        if self.folder is None or not self.folder.exists():
            return
        shutil.rmtree(self.folder, ignore_errors=True)
        if self.folder.parent.name == ".build-cache":
            with contextlib.suppress(OSError):  # other builds' caches are still there
                self.folder.parent.rmdir()


def _write_quick(path: Path, data: bytes) -> None:
    """Write through a temporary name and a rename, without fsync: a cache entry that a crash
    leaves incomplete fails its sha256 check and is recomputed."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def cache_folder(root: str | os.PathLike[str], manifest_id: str, cache_dir: str | None) -> Path:
    """``--cache-dir`` or ``<root>/.build-cache/<manifest id>``."""
    if cache_dir:
        return Path(cache_dir).expanduser() / manifest_id
    return Path(root) / ".build-cache" / manifest_id


# -- parallel, ordered, bounded ------------------------------------------------------------------
J = TypeVar("J")
R = TypeVar("R")


def _die_with(parent: int) -> None:
    """Worker initializer: end this process as soon as ``parent`` is gone, even when it was
    killed (SIGKILL runs no clean-up): the kernel's parent-death signal on Linux, and a watch
    thread everywhere."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # it died before the line above
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="agl-parent-watch", daemon=True).start()


def stream_results(fn: Callable[[J], R], jobs: Sequence[J], workers: int) -> Iterator[R]:
    """``map(fn, jobs)`` in job order, on ``workers`` processes: this one and ``workers - 1``
    pool workers, with at most ``2 * workers`` jobs ahead, so that finished results never pile up in
    memory. Pool workers end with this process.

    This process takes every ``workers``-th job itself, and any job a pool worker has not started
    when its turn comes (while they start up, or fall behind on a busy machine), so a build
    with more workers is never held up waiting for idle pool workers.

    ``fn`` must be a module-level function (pool workers are started with ``spawn``).
    """
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield fn(job)
        return
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers - 1,
        mp_context=context,
        initializer=_die_with,
        initargs=(os.getpid(),),
    )
    ready = pool.submit(os.getpid)  # done once a pool worker runs: only then hand it jobs
    futures: dict[int, Future[R]] = {}
    ahead = 0
    try:
        for index, job in enumerate(jobs):
            if ready.done():
                ahead = max(ahead, index + 1)
                while ahead < len(jobs) and ahead <= index + 2 * workers:
                    if ahead % workers:
                        futures[ahead] = pool.submit(fn, jobs[ahead])
                    ahead += 1
            future = futures.pop(index, None)
            if future is None or future.cancel():
                yield fn(job)
            else:
                yield future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# -- no-change rebuilds ----------------------------------------------------------------------------
#: The header keys that, equal, say a manifest was built by the same builder with the same options.
SAME_BUILD_KEYS = ("schema_version", "id", "dataset", "version", "grid", "protocol", "modalities")


def already_built(writer: ManifestWriter) -> bool:
    """True when ``writer``'s target folder holds a manifest with the header and ``builder``
    record (name, parameters, agl-bench version) ``writer`` would write, and every file listed
    in it matches its sha256: rebuilding would give the same bytes, so nothing is generated.

    Raises:
        ManifestError: The header matches but a file is damaged or missing (a rebuild would
            not repair it: versions are immutable).
    """
    from agl_bench.data.manifest import MANIFEST_FILE, load_manifest, verify_manifest

    target = writer.target
    if not (target / MANIFEST_FILE).is_file():
        return False
    try:
        existing = load_manifest(target).doc
    except AglError:
        return False
    wanted = json.loads(json.dumps({k: writer.doc[k] for k in (*SAME_BUILD_KEYS, "builder")}))
    if any(existing.get(k) != v for k, v in wanted.items()):
        return False
    report = verify_manifest(target)
    if not report.ok:
        raise ManifestError(
            f"{target} was built with these options but is damaged ({report.problems[0]}); "
            f"remove the folder and build again"
        )
    return True


# -- interruptions ---------------------------------------------------------------------------------
def _partials(root: Path, manifest_id: str) -> list[Path]:
    return sorted(root.glob(f".{manifest_id}.*.partial"))


@contextlib.contextmanager
def build_lock(
    root: str | os.PathLike[str], manifest_id: str, wait: bool = False
) -> Iterator[None]:
    """Hold ``<root>/.<id>.lock`` for the build; a second build of the same id into the same
    folder fails at once (``wait=True``: waits for the first to end). Holding it, no other build
    of the id is running, so every ``.<id>.*.partial`` folder left there is a killed build's
    leftover and is removed."""
    base = Path(root)
    base.mkdir(parents=True, exist_ok=True)
    lock = base / f".{manifest_id}.lock"
    try:
        import fcntl
    except ImportError:  # no advisory locks (Windows): nothing can tell a leftover from a build
        yield
        return
    handle = open(lock, "a+b")  # noqa: SIM115 (closed below, after the unlink)
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except OSError:
            raise AglError(
                f"another build of {manifest_id} into {base} is running (it holds {lock}); wait "
                f"for it to end, or pass another --out"
            ) from None
        for leftover in _partials(base, manifest_id):
            shutil.rmtree(leftover, ignore_errors=True)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                lock.unlink()
    finally:
        handle.close()


class BuildTerminated(SystemExit):
    """Raised in the main thread on SIGTERM, so that ``finally`` blocks and context managers
    remove the half-written manifest and stop the workers, as after Ctrl-C."""


@contextlib.contextmanager
def sigterm_as_exit() -> Iterator[None]:
    """Turn SIGTERM into :class:`BuildTerminated` while the block runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise BuildTerminated(128 + signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
