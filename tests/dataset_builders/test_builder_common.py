"""Shared pieces of the real-data builders: stable splits, options, size policy, file listing,
ordered parallel map with workers that die with their parent, cache, build lock."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from agl_bench.core.errors import AglError, DependencyError
from agl_bench.core.protocol import Grid
from agl_bench.data.manifest import ManifestWriter
from agl_bench.dataset_builders._common import SceneError, SceneResult, require
from agl_bench.dataset_builders._files import is_junk, list_files
from agl_bench.dataset_builders._images import plan_fit
from agl_bench.dataset_builders._options import (
    add_option_arguments,
    option,
    options_from_args,
    recorded,
)
from agl_bench.dataset_builders._run import SceneCache, build_lock, cache_key, stream_results
from agl_bench.dataset_builders.base import paper_splits, stable_split


def test_paper_splits_are_70_15_15_in_expectation_and_seeded() -> None:
    scenes = [f"{22000000 + 37 * i}_15" for i in range(2000)]
    split = paper_splits(scenes, seed=0)
    shares = {s: list(split.values()).count(s) / len(scenes) for s in ("train", "val", "test")}
    # binomial standard deviation at n = 2000: 0.010 (train), 0.008 (val, test); 3 sigma margin
    assert shares["train"] == pytest.approx(0.70, abs=0.03)
    assert shares["val"] == pytest.approx(0.15, abs=0.025)
    assert shares["test"] == pytest.approx(0.15, abs=0.025)
    assert paper_splits(reversed(scenes), seed=0) == split  # order of discovery does not matter
    assert paper_splits(scenes, seed=1) != split


def test_no_scene_moves_another() -> None:
    scenes = [f"{24000000 + i}_15" for i in range(60)]
    full = paper_splits(scenes, seed=0)
    for gone in (scenes[0], scenes[17], scenes[-1]):
        rest = paper_splits([s for s in scenes if s != gone], seed=0)
        assert rest == {s: v for s, v in full.items() if s != gone}
    with_junk = paper_splits([*scenes, "._24000001_15"], seed=0)
    assert {s: with_junk[s] for s in scenes} == full
    assert stable_split(scenes[3], 0) == full[scenes[3]]


def test_plan_fit() -> None:
    crop = plan_fit(1500, 1500, 5, 5, 300, "crop")
    assert crop.offset == (0, 0) and crop.resized == (1500, 1500)
    with pytest.raises(SceneError, match="too small for a 5x5 grid of 300 px cells"):
        plan_fit(901, 1182, 5, 5, 300, "crop")
    resize = plan_fit(1024, 1024, 5, 5, 300, "resize")
    assert resize.resized == (1500, 1500)
    with pytest.raises(SceneError, match=r"need 2\.14x enlargement, more than the 2x limit"):
        plan_fit(700, 2000, 5, 5, 300, "resize")
    t = plan_fit(120, 110, 5, 5, 20, "crop").transform((1.0, 0.0, 100.0, 0.0, -1.0, 500.0))
    assert t == (1.0, 0.0, 105.0, 0.0, -1.0, 490.0)
    image = np.arange(120 * 110 * 3, dtype=np.uint8).reshape(120, 110, 3)
    assert plan_fit(120, 110, 5, 5, 20, "resize").image(image).shape == (100, 100, 3)


def test_junk_files_are_ignored_by_name(tmp_path: Path) -> None:
    for name in ("a_15.tiff", "._a_15.tiff", ".DS_Store", "Thumbs.db", "b_15.TIF", "c.txt"):
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in list_files(tmp_path, (".tif", ".tiff"))] == ["a_15.tiff", "b_15.TIF"]
    assert is_junk("__MACOSX") and is_junk("thumbs.db") and not is_junk("_a.tif")


@dataclass(frozen=True, kw_only=True)
class _Opts:
    source: str = option(help="folder", record=False)
    grid: int = option(5, help="cells per side", scene=True)
    ratio: float = option(0.5, help="a fraction")
    names: tuple[str, ...] | None = option(None, help="comma list")
    fast: bool = option(False, help="a switch", record=False, group="build")
    k: int = option(5, help=None)


def test_options_give_flags_values_and_params() -> None:
    parser = argparse.ArgumentParser()
    add_option_arguments(parser, _Opts)
    text = parser.format_help()
    assert "--grid GRID" in text and "(default 5)" in text and "--fast" in text
    assert "--k" not in text  # help=None: recorded, no flag
    args = parser.parse_args(["--source", "s", "--names", "b, a,b", "--ratio", "0.25"])
    opts = _Opts(**options_from_args(_Opts, args))
    assert opts == _Opts(source="s", names=("a", "b"), ratio=0.25)
    assert recorded(opts) == {"grid": 5, "ratio": 0.25, "names": ["a", "b"], "k": 5}
    assert recorded(opts, scene_only=True) == {"grid": 5}
    with pytest.raises(SystemExit):
        parser.parse_args([])  # --source is required


def _square(x: int) -> int:
    return x * x


def test_stream_results_keeps_order_in_parallel() -> None:
    jobs = list(range(20))
    assert list(stream_results(_square, jobs, workers=1)) == [j * j for j in jobs]
    assert list(stream_results(_square, jobs, workers=2)) == [j * j for j in jobs]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")  # a zombie is dead, only not yet reaped


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.slow
def test_workers_die_with_a_killed_parent(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import os, sys, time
        sys.path[:0] = {sys.path!r}
        from agl_bench.dataset_builders._run import stream_results
        from test_builder_common import _record_and_sleep
        quick = [("", 0.5)] * 60  # taken by this process alone until the pool worker is up
        slow = [({str(tmp_path)!r}, 120.0)] * 4
        list(stream_results(_record_and_sleep, quick + slow, workers=2))
        """
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), *sys.path])}
    parent = subprocess.Popen([sys.executable, "-c", script], env=env)
    deadline = time.monotonic() + 120
    while len(list(tmp_path.glob("*.pid"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    pids = [int(p.stem) for p in tmp_path.glob("*.pid")]
    assert len(pids) == 2, "the pool worker did not start"  # this process and its worker, both busy
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 20  # the watch polls every 0.5 s; PDEATHSIG is immediate
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in pids)


def _record_and_sleep(job: tuple[str, float]) -> None:
    folder, seconds = job
    if folder:
        (Path(folder) / f"{os.getpid()}.pid").write_text("")
    time.sleep(seconds)


def test_scene_cache_round_trip_and_damage(tmp_path: Path) -> None:
    cache = SceneCache(tmp_path)
    key = cache_key("masa", {"grid": 5}, "abc")
    assert cache_key("masa", {"grid": 6}, "abc") != key
    result = SceneResult(
        "s", files={"image.jpg": b"pixels"}, record={"meta": {"x": 1}}, warnings=["w"]
    )
    cache.put(key, result)
    hit = cache.get(key, "s")
    assert hit is not None and hit.cached and hit.files == result.files and hit.warnings == ["w"]
    (tmp_path / f"{key}.image.jpg").write_bytes(b"half")  # a damaged entry is a miss
    assert cache.get(key, "s") is None
    assert SceneCache(None).get(key, "s") is None


def test_build_lock_removes_a_killed_builds_leftovers(tmp_path: Path) -> None:
    writer = ManifestWriter(tmp_path, "masa", 1, Grid.square(5), [4], 5, 0, ["aerial"], {})
    writer.__enter__()  # what a SIGKILL leaves: the folder, never __exit__
    writer.add_file("images/test/a.jpg", b"x" * 1000)
    other = ManifestWriter(tmp_path, "xbd", 1, Grid.square(5), [4], 5, 0, ["aerial"], {})
    other.__enter__()  # another id's build: not touched
    assert len(list(tmp_path.glob(".masa-5x5-v1.*.partial"))) == 1
    with build_lock(tmp_path, "masa-5x5-v1"):
        assert not list(tmp_path.glob(".masa-5x5-v1.*.partial"))
        with (
            pytest.raises(AglError, match="another build of masa-5x5-v1"),
            build_lock(tmp_path, "masa-5x5-v1"),
        ):
            pass
    assert [p.name.split(".")[1] for p in tmp_path.glob(".*.partial")] == ["xbd-5x5-v1"]
    assert not (tmp_path / ".masa-5x5-v1.lock").exists()
    other.__exit__(None, None, None)


def test_missing_dependency_names_the_pip_command() -> None:
    with pytest.raises(DependencyError, match=r'pip install "agl-bench\[geo\]"'):
        require("surely_not_installed_mod", 'pip install "agl-bench[geo]"', "building Masa")


@pytest.mark.parametrize(
    ("builder", "kwargs", "flag"),
    [
        ("xbd", {"observe": "mid"}, "--observe"),
        ("masa", {"split_policy": "x"}, "--split-policy"),
        ("masa", {"size_policy": "stretch"}, "--size-policy"),
    ],
)
def test_an_option_outside_its_choices_is_refused_by_name(
    builder: str, kwargs: dict[str, str], flag: str
) -> None:
    """Options declared with choices are checked once, by the skeleton, for every builder."""
    from agl_bench.core.errors import AglError
    from agl_bench.dataset_builders.masa import MasaBuilder
    from agl_bench.dataset_builders.xbd import XbdBuilder

    cls = {"xbd": XbdBuilder, "masa": MasaBuilder}[builder]
    with pytest.raises(AglError, match=f"{flag} must be one of"):
        cls(source=".", **kwargs).check()  # type: ignore[arg-type]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_synthetic_build_workers_die_with_a_killed_parent(tmp_path: Path) -> None:
    """The synthetic world's render pool, too: ``kill -9`` of the build leaves no worker
    rendering on (they had kept the cores busy until their chunk ended)."""
    script = textwrap.dedent(
        f"""
        import os, sys, time
        sys.path[:0] = {sys.path!r}
        from pathlib import Path
        from agl_bench.dataset_builders import synthetic

        def busy(job):
            (Path({str(tmp_path)!r}) / f"{{os.getpid()}}.pid").write_text("")
            time.sleep(120)

        synthetic._render = busy
        builder = synthetic.SyntheticBuilder(n_train=20, n_val=2, n_test=2, cell_px=8, workers=2)
        builder.build({str(tmp_path / "out")!r}, progress=False)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 120
    while len(list(tmp_path.glob("*.pid"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    pids = [int(p.stem) for p in tmp_path.glob("*.pid")]
    assert len(pids) == 2, "the render pool did not start"
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 20
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in pids)
