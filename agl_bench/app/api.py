"""The public Python API: evaluate an agent, read results, submit them, exact references, plots.

Everything here is also exported from ``agl_bench`` itself (loaded on first use, so
``import agl_bench`` stays light)::

    import agl_bench

    results = agl_bench.evaluate("random", manifest="synthetic-5x5-v3", split="test")
    results.sr, results.per_distance        # mean SR, SR per C
    print(results.table())                  # the table `agl-bench run` prints
    results.write("random.json")            # the results file `agl-bench run` writes
    agl_bench.plot([results], "sr.png")
    agl_bench.submit(results, leaderboard="board.json")
    agl_bench.reference("blind", grid=5, budget=10)["mean"]   # 0.7967

``evaluate`` takes a registered agent name (built with ``agent_args``), any agent object (see
:mod:`agl_bench.agent_api.base`), or a stable-baselines3 / sb3-contrib model or policy (wrapped in
:class:`~agl_bench.agents.sb3.SB3Agent`).
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from agl_bench.core.errors import AglError

__all__ = [
    "Results",
    "evaluate",
    "load_results",
    "plot",
    "reference",
    "register_manifest",
    "submit",
]


class Results(Mapping[str, Any]):
    """A results document (what ``agl-bench run`` writes), read-only, with shortcuts.

    It is a mapping over the document's top-level keys (``agent``, ``dataset``, ``protocol``,
    ``metrics``, ``reference``, ``episodes``, ``provenance``).

    Attributes:
        doc: The document itself.
        path: The file it was read from or last written to (None: not written).
        manifest: The loaded manifest the run used, when :func:`evaluate` made it (so that
            :func:`submit` checks the episodes against it); None when read from a file.
    """

    def __init__(
        self,
        doc: Mapping[str, Any],
        path: str | os.PathLike[str] | None = None,
        manifest: Any = None,
    ) -> None:
        self.doc: dict[str, Any] = dict(doc)
        self.path: Path | None = None if path is None else Path(path)
        self.manifest = manifest

    def __getitem__(self, key: str) -> Any:
        return self.doc[key]

    def to_json(self) -> str:
        """The results file's text (what :meth:`write` writes; schema ``schema_version``)."""
        from agl_bench.score.results import results_json

        return results_json(self.doc)

    @classmethod
    def from_json(cls, text: str | Mapping[str, Any], where: str = "results") -> Results:
        """Results from a results file's text (or its parsed document), checked as
        :func:`load_results` checks a file: schema version, top-level keys, blocks."""
        import json

        from agl_bench.core.errors import ResultsError
        from agl_bench.score.results import check_results_doc

        if isinstance(text, str):
            try:
                doc = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ResultsError(f"{where} is not JSON ({exc.msg} at char {exc.pos})") from None
        else:
            doc = dict(text)
        return cls(check_results_doc(doc, where))

    def __iter__(self) -> Iterator[str]:
        return iter(self.doc)

    def __len__(self) -> int:
        return len(self.doc)

    def __repr__(self) -> str:
        where = f", path={str(self.path)!r}" if self.path is not None else ""
        return (
            f"Results(agent={self.agent!r}, manifest={self.doc['dataset']['manifest_id']!r}, "
            f"split={self.doc['dataset']['split']!r}, sr={self.sr:.4f}{where})"
        )

    @property
    def agent(self) -> str:
        return str(self.doc["agent"]["name"])

    @property
    def sr(self) -> float:
        """The run's SR: the mean over C (paper track) or pooled over episodes (search track)."""
        return float(self.doc["metrics"]["sr"])

    @property
    def normalized(self) -> float | None:
        """``(SR - blind) / (1 - blind)``: 0 = the blind optimum, 1 = perfect."""
        value = self.doc["metrics"].get("normalized")
        return None if value is None else float(value)

    @property
    def per_distance(self) -> dict[int, float]:
        """SR per distance C."""
        return {int(c): float(m["sr"]) for c, m in self.doc["metrics"]["per_distance"].items()}

    @property
    def episodes(self) -> list[dict[str, Any]]:
        """One record per episode and trial."""
        return list(self.doc["episodes"])

    def table(self) -> str:
        """The header, the table and the per-trial line that ``agl-bench run`` prints."""
        from agl_bench.score.tables import header_line, results_table, trials_line

        return "\n".join([header_line(self.doc), results_table(self.doc), trials_line(self.doc)])

    def write(self, path: str | os.PathLike[str], force: bool = False) -> Path:
        """Write the results file atomically; an existing file is kept unless ``force``."""
        from agl_bench.score.results import write_results

        out = Path(path).expanduser()
        if out.is_dir():
            raise AglError(f"{out} is a folder; give a file name such as results.json")
        if out.exists() and not force:
            raise AglError(f"{out} exists; pass force=True to overwrite it, or another path")
        write_results(out, self.doc)
        self.path = out
        return out


def _as_agent(agent: Any, agent_args: Mapping[str, Any] | None) -> tuple[Any, dict[str, Any]]:
    """What :func:`~agl_bench.run.runner.run_agent` takes (a registry name, built there, or an agent
    object) and the constructor arguments to record for it."""
    kwargs = dict(agent_args or {})
    if isinstance(agent, str):
        return agent, kwargs
    if kwargs:
        raise AglError("agent_args are for agents given by name; this agent is built already")
    if _is_sb3(agent):
        from agl_bench.agents.sb3 import SB3Agent

        return SB3Agent(agent), {"model": agent}  # not JSON: recorded as not re-buildable
    sb3 = sys.modules.get("agl_bench.agents.sb3")  # an SB3Agent exists only once it is imported
    if sb3 is not None and isinstance(agent, sb3.SB3Agent) and agent.path is not None:
        recorded = {"path": agent.path, "deterministic": agent.deterministic}
        if agent.name != "sb3":
            recorded["name"] = agent.name
        if agent.observation == "embeddings":
            recorded["encoder"] = agent.encoder_spec
        return "sb3", recorded  # rebuilt from the registry: the results can be reproduced
    return agent, {}


def _is_sb3(obj: Any) -> bool:
    """A stable-baselines3 algorithm or policy (not already an agent)."""
    if callable(getattr(obj, "act", None)):
        return False
    module = type(obj).__module__ or ""
    return module.startswith(("stable_baselines3", "sb3_contrib")) or module.split(".")[0] in (
        "stable_baselines3",
        "sb3_contrib",
    )


def _manifest(manifest: Any, track: str | None, progress: bool) -> Any:
    from agl_bench.core.tracks import get_track
    from agl_bench.data.datasets import resolve_manifest
    from agl_bench.data.manifest import Manifest

    if isinstance(manifest, Manifest):
        return manifest
    wanted = get_track(track) if track is not None else None
    spec = None if manifest is None else os.fspath(manifest)
    loaded = resolve_manifest(spec, quiet=not progress, track=wanted)
    if wanted is not None and loaded.track.name != wanted.name:
        raise AglError(
            f"track={track!r}, but manifest {loaded.id} holds {loaded.track.name}-track episodes"
        )
    return loaded


def evaluate(
    agent: Any,
    manifest: Any = None,
    split: str = "test",
    *,
    budget: int | None = None,
    distances: Sequence[int] | str | None = None,
    modality: str = "aerial",
    trials: int | None = None,
    seed: int = 0,
    track: str | None = None,
    mode: str = "auto",
    agent_args: Mapping[str, Any] | None = None,
    progress: bool = False,
    out: str | os.PathLike[str] | None = None,
    salt: str | None = None,
    isolate: str | bool | None = None,
) -> Results:
    """Evaluate ``agent`` on a manifest's fixed episodes, as ``agl-bench run`` does.

    Args:
        agent: A registered agent name (``"random"``, ``"ppo"``, a plug-in), an agent object,
            or a stable-baselines3 / sb3-contrib model or policy.
        manifest: A manifest folder, id (``synthetic-5x5-v3``) or loaded manifest; None: the
            default synthetic world of ``track`` (built on first use).
        split: The split to evaluate (``test`` or ``val``).
        budget: Step budget B (default: the track's for the manifest's grid).
        distances: Distances C (a sequence or ``"4-8"``; default: the manifest's).
        modality: Goal modality: ``aerial``, ``ground`` or ``text``.
        trials: Trials (default 5 for stochastic agents, 1 otherwise).
        seed: Seed of trial 0 (trial t uses seed + t).
        track: ``paper`` or ``search``: the default manifest's track (must match a given one).
        mode: ``auto``, ``batched`` or ``gym``.
        agent_args: Constructor arguments of an agent given by name (recorded in the results,
            so ``agl-bench reproduce`` rebuilds it).
        progress: Show progress bars (and the default world's build).
        out: Also write the results file here (an existing file is refused).
        salt: The run's secret salt (default: a fresh one, recorded in the results after the
            run); pass a results file's ``protocol.salt`` to repeat that run exactly.
        isolate: Build and run the agent (a registry name) in a sandboxed child process that
            sees only its observations: ``True`` / ``"auto"``, ``"bwrap"``, ``"unshare"``, or
            ``"process"`` (a plain child, labelled unsandboxed). See :mod:`agl_bench.run.isolation`.
    """
    from agl_bench.core.protocol import parse_distances
    from agl_bench.run.runner import run_agent

    built, kwargs = _as_agent(agent, agent_args)
    loaded = _manifest(manifest, track, progress)
    wanted = parse_distances(distances) if isinstance(distances, str) else distances
    target = None if out is None else Path(out).expanduser()
    if target is not None and target.exists():
        raise AglError(f"{target} exists; pass another out= or remove it first")
    doc = run_agent(
        built,
        loaded,
        split=split,
        budget=budget,
        distances=None if wanted is None else tuple(int(d) for d in wanted),
        modality=modality,
        trials=trials,
        seed=seed,
        mode=mode,
        progress=progress,
        agent_kwargs=kwargs,
        salt=salt,
        isolate=isolate,
    )
    results = Results(doc, manifest=loaded)
    if target is not None:
        results.write(target)
    return results


def load_results(path: str | os.PathLike[str]) -> Results:
    """Read and check a results file (any schema version ``agl-bench`` reads)."""
    from agl_bench.score.results import load_results as load

    return Results(load(Path(path).expanduser()), path)


def _doc(item: Results | Mapping[str, Any] | str | os.PathLike[str]) -> dict[str, Any]:
    if isinstance(item, Results):
        return item.doc
    if isinstance(item, Mapping):
        return dict(item)
    return load_results(item).doc


def submit(
    results: Results | str | os.PathLike[str],
    leaderboard: str | os.PathLike[str] | None = None,
    *,
    name: str | None = None,
    manifest: Any = None,
    reproduce: bool = False,
    dry_run: bool = False,
) -> Any:
    """Check a results file and add it to a leaderboard, as ``agl-bench submit`` does.

    Args:
        results: A :class:`Results` or a results file.
        leaderboard: The board file (default ``$AGL_BENCH_HOME/leaderboard.json``, created from
            the packaged board on first use).
        name: Display name (default: the agent's name).
        manifest: The manifest the run used (default: the one :func:`evaluate` ran on, else
            resolved from the results' manifest id).
        reproduce: Re-run the agent first: the entry enters the ``reproduced`` tier.
        dry_run: Check only; write nothing.

    Returns the :class:`~agl_bench.leaderboard.submit.SubmitOutcome` (``entry``, ``rank``,
    ``of``, ``board``).
    """
    from agl_bench.leaderboard.submit import submit as submit_file

    kwargs: dict[str, Any] = {
        "leaderboard": leaderboard,
        "name": name,
        "manifest": str(manifest) if isinstance(manifest, os.PathLike) else manifest,
        "dry_run": dry_run,
        "reproduce": reproduce,
    }
    if isinstance(results, Results):
        from agl_bench.score.results import write_results

        if manifest is None:
            kwargs["manifest"] = results.manifest
        if results.path is not None and results.path.is_file():
            return submit_file(results.path, **kwargs)  # what it was written to: errors name it
        with tempfile.TemporaryDirectory() as tmp:
            file = Path(tmp) / "results.json"
            write_results(file, results.doc)
            return submit_file(file, **kwargs)
    return submit_file(Path(results).expanduser(), **kwargs)


def register_manifest(manifest: Any, leaderboard: str | os.PathLike[str] | None = None) -> Any:
    """Add a manifest (folder, id or loaded) to a board's known dataset versions after
    verifying every file, as ``agl-bench submit --register-manifest`` does; returns
    ``(manifest, board path, added)``."""
    from agl_bench.leaderboard.submit import register_manifest as register

    return register(str(manifest) if isinstance(manifest, os.PathLike) else manifest, leaderboard)


def reference(
    kind: str,
    grid: int | None = None,
    budget: int | None = None,
    distances: Sequence[int] | str | None = None,
    track: str = "paper",
) -> dict[str, Any]:
    """Exact reference SR, as ``agl-bench reference`` prints it.

    Args:
        kind: ``random`` (the uniform-valid-action random walk, dynamic programming) or
            ``blind`` (the best agent that never looks; a proven bound where too large).
        grid: Cells per side (default: the track's grid).
        budget: Step budget (default: the track's for the grid).
        distances: Distances C (default: the track's set for the grid).
        track: ``paper`` (SR the mean over C) or ``search`` (SR pooled, also per bin of C).

    Returns ``{"kind", "track", "grid", "budget", "distances", "exact", "sr", "mean"}``: ``sr``
    maps each C (paper) or bin label (search) to its SR, ``mean`` is the track's SR (the mean
    over C, or pooled); a blind bound adds ``upper`` and ``upper_mean``.
    """
    from agl_bench.score.reference import exact_reference

    return exact_reference(kind, track, grid, budget, distances).to_api()


def plot(
    results: Sequence[Results | Mapping[str, Any] | str | os.PathLike[str]]
    | Results
    | str
    | os.PathLike[str],
    out: str | os.PathLike[str],
    reference: bool = True,
    dpi: int = 300,
) -> Path:
    """Plot SR per distance (or per bin of C on the search track) of one or more results or
    sweep files, with the exact random-walk and blind references unless ``reference=False``, as
    ``agl-bench plot`` does (:func:`agl_bench.score.render.plot_results`: the format from the
    extension, one panel per setting, privileged runs dashed). Returns the file written."""
    from agl_bench.score.render import plot_results

    items = [results] if isinstance(results, Results | str | os.PathLike) else list(results)
    if not items:
        raise AglError("plot needs at least one results document")
    runs = [item if isinstance(item, str | os.PathLike) else _doc(item) for item in items]
    report = plot_results(runs, Path(out).expanduser(), dpi=dpi, reference=reference)
    return Path(report.path)
