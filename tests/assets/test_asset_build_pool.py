"""The asset build's worker pool: recycling, crashes, time limits, interruption, workers dying with the build.

Stand-in assets are tiny boxes written by the tests (convex: no V-HACD, a few ms each). Faults are injected by
monkeypatching ``process_asset`` where the worker pool calls it (``assets.build_pool``): workers are forked,
so they run the patched function.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import trimesh

from assets import Library, build_library
from assets import build as build_mod
from assets import build_pool as pool_mod
from geometry.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers are forked (Linux)")


def _boxes(folder: Path, n: int) -> Path:
    """``n`` boxes of distinct sizes (distinct content keys) as ``folder/box/bNNN.obj``."""
    for i in range(n):
        path = folder / "box" / f"b{i:03d}.obj"
        path.parent.mkdir(parents=True, exist_ok=True)
        trimesh.creation.box(extents=(0.1 + 0.01 * i, 0.2, 0.1)).export(path)
    return folder


def _patch(monkeypatch, fault):
    """Run ``fault(asset, key)`` in the worker before the real ``process_asset``; the entry notes the worker pid."""
    real = pool_mod.process_asset

    def patched(asset, lib_root, opts, key, val_fraction, split_seed, *rest):
        fault(asset, key, lib_root)
        entry = real(asset, lib_root, opts, key, val_fraction, split_seed, *rest)
        entry["notes"] = entry["notes"] + [f"pid {os.getpid()}"]
        return entry

    monkeypatch.setattr(pool_mod, "process_asset", patched)


def _attempt_log(tmp_path: Path):
    log = tmp_path / "attempts.txt"

    def note(asset) -> None:
        with open(log, "a") as f:
            f.write(asset.source_id + "\n")

    return log, note


def _hidden(lib_dir: Path) -> list[Path]:
    return [p for p in (lib_dir / "assets").iterdir() if p.name.startswith(".")]


def test_more_assets_than_workers_times_recycling_finishes(tmp_path, monkeypatch):
    _patch(monkeypatch, lambda asset, key, root: None)
    n, recycle = 14, 2  # 2 workers x 2 assets per worker, 14 assets: every worker is replaced several times
    t0 = time.monotonic()
    summary = build_library(f"folder:{_boxes(tmp_path / 'src', n)}", tmp_path / "lib", workers=2,
                            recycle_after=recycle, progress=False, save_every=3)
    assert time.monotonic() - t0 < 120  # no stall (3.6 s on this VM's 2 busy cores)
    assert summary.added == n and not summary.rejected, summary.lines()
    lib = Library.open(tmp_path / "lib")
    pids = {note for e in lib for note in e["notes"] if note.startswith("pid ")}
    assert len(pids) >= n // recycle  # recycled: no worker took more than ``recycle`` assets
    assert not _hidden(tmp_path / "lib")


def test_a_crashing_worker_costs_only_its_asset_after_one_retry(tmp_path, monkeypatch):
    log, note = _attempt_log(tmp_path)

    def fault(asset, key, root):
        note(asset)
        if asset.source_id == "box/b003.obj":
            os.kill(os.getpid(), signal.SIGKILL)  # as a segfault in a mesh library would

    _patch(monkeypatch, fault)
    summary = build_library(f"folder:{_boxes(tmp_path / 'src', 6)}", tmp_path / "lib", workers=2, progress=False)
    assert summary.added == 5
    assert list(summary.rejected) == ["box/b003.obj"]
    assert "crashed" in summary.rejected["box/b003.obj"] and "SIGKILL" in summary.rejected["box/b003.obj"]
    assert log.read_text().split().count("box/b003.obj") == 2  # retried once
    rejected = json.loads((tmp_path / "lib" / "rejected.json").read_text())
    assert [r["source_id"] for r in rejected.values()] == ["box/b003.obj"]
    assert len(Library.open(tmp_path / "lib")) == 5


def test_a_crash_that_does_not_repeat_costs_nothing(tmp_path, monkeypatch):
    flag = tmp_path / "crashed-once"

    def fault(asset, key, root):
        if asset.source_id == "box/b001.obj" and not flag.exists():
            flag.touch()
            os._exit(3)

    _patch(monkeypatch, fault)
    summary = build_library(f"folder:{_boxes(tmp_path / 'src', 4)}", tmp_path / "lib", workers=2, progress=False)
    assert summary.added == 4 and not summary.rejected


def test_a_hanging_worker_is_killed_after_the_time_limit(tmp_path, monkeypatch):
    """The limit applies to every asset: 10 s, where a box takes at most 0.5 s on this VM's 2 busy cores (with
    1.5 s a healthy asset could be cut on a busier machine); the hung one sleeps 600 s."""
    log, note = _attempt_log(tmp_path)

    def fault(asset, key, root):
        note(asset)
        if asset.source_id == "box/b002.obj":
            Path(root, "assets", f".{key}.half").mkdir()  # as process_asset's temp folder
            time.sleep(600)  # as V-HACD looping

    _patch(monkeypatch, fault)
    src, lib_dir = _boxes(tmp_path / "src", 5), tmp_path / "lib"
    t0 = time.monotonic()
    summary = build_library(f"folder:{src}", lib_dir, workers=2, progress=False, asset_timeout_s=10)
    assert time.monotonic() - t0 < 300  # killed at the limit, not waited for
    assert summary.added == 4
    assert summary.rejected == {"box/b002.obj": "timed out after 10 s"}
    assert log.read_text().split().count("box/b002.obj") == 1  # a time-out is not retried in the same run
    assert not _hidden(lib_dir)
    again = build_library(f"folder:{src}", lib_dir, workers=2, progress=False, asset_timeout_s=10)
    assert again.skipped_rejected == 1 and again.skipped_existing == 4 and again.added == 0


def test_stale_temp_folders_are_removed_when_a_build_starts(tmp_path):
    lib_dir = tmp_path / "lib"
    (lib_dir / "assets" / ".0123456789abcdef.x1y2z3").mkdir(parents=True)
    (lib_dir / "assets" / ".0123456789abcdef.x1y2z3" / "visual.obj").write_text("v 0 0 0\n")
    summary = build_library(f"folder:{_boxes(tmp_path / 'src', 1)}", lib_dir, workers=1, progress=False)
    assert summary.added == 1 and not _hidden(lib_dir)


def test_a_second_build_of_the_same_library_waits_for_the_first(tmp_path, capfd):
    import fcntl
    import threading

    src, lib_dir = _boxes(tmp_path / "src", 2), tmp_path / "lib"
    lib_dir.mkdir()
    with open(lib_dir / build_mod.BUILD_LOCK, "a+") as held:  # as a build in another process would
        fcntl.flock(held, fcntl.LOCK_EX)
        result = {}
        t = threading.Thread(target=lambda: result.update(s=build_library(f"folder:{src}", lib_dir, workers=1,
                                                                           progress=False)))
        t.start()
        time.sleep(1.0)
        assert t.is_alive() and not (lib_dir / "library.json").exists()
        fcntl.flock(held, fcntl.LOCK_UN)
    t.join(300)
    assert not t.is_alive() and result["s"].added == 2
    assert "another build of the asset library" in capfd.readouterr().err


def test_a_build_says_what_it_builds_where(tmp_path, capfd):
    lib_dir = tmp_path / "lib"
    build_library(f"folder:{_boxes(tmp_path / 'src', 2)}", lib_dir, workers=1, progress=True)
    assert f"(2 assets) at {lib_dir} on 1 worker process" in capfd.readouterr().err
    line = build_mod._announcement("builtin", lib_dir, 272, 2, 600.0)
    assert line.startswith(f"building the built-in asset library (272 assets) at {lib_dir}, about ")
    assert " min on 2 worker processes; an asset taking over 600 s is skipped" in line


@pytest.mark.parametrize("kwargs, name", [({"limit": -2}, "limit"), ({"workers": 0}, "workers"),
                                          ({"workers": -1}, "workers"), ({"asset_timeout_s": 0}, "asset_timeout_s"),
                                          ({"recycle_after": 0}, "recycle_after")])
def test_bad_counts_are_config_errors(tmp_path, kwargs, name):
    with pytest.raises(ConfigError, match=rf"^{name} is .*expected"):
        build_library(f"folder:{_boxes(tmp_path / 'src', 1)}", tmp_path / "lib", progress=False, **kwargs)


# --------------------------------------------------------------------- a build in a subprocess, then killed
_SCRIPT = """
import os, sys, tempfile, time
sys.path.insert(0, {root!r})
from pathlib import Path
from assets import build as build_mod
from assets import build_pool as pool_mod

real = pool_mod.process_asset
def process_asset(asset, lib_root, opts, key, val_fraction, split_seed, *rest):
    if asset.source_id >= "box/b002.obj":  # the first two finish, the others hang half-built
        Path(tempfile.mkdtemp(prefix=f".{{key}}.", dir=Path(lib_root) / "assets"))
        Path({pids!r}, str(os.getpid())).touch()
        time.sleep(600)
    return real(asset, lib_root, opts, key, val_fraction, split_seed, *rest)
pool_mod.process_asset = process_asset

def on_sigterm(signum, frame):  # what pipelines/cli.py does
    raise KeyboardInterrupt
signal_ = __import__("signal"); signal_.signal(signal_.SIGTERM, on_sigterm)
try:
    build_mod.build_library("folder:" + {src!r}, {lib!r}, workers=3, progress=False, save_every=1)
except KeyboardInterrupt:
    sys.exit(130)
"""


def _start_build(tmp_path: Path) -> tuple[subprocess.Popen, Path, Path]:
    src, lib_dir, pids = _boxes(tmp_path / "src", 4), tmp_path / "lib", tmp_path / "pids"
    pids.mkdir()
    script = tmp_path / "build.py"
    script.write_text(textwrap.dedent(_SCRIPT).format(root=str(ROOT), pids=str(pids), src=str(src), lib=str(lib_dir)))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 300  # a moment on idle cores
    while time.monotonic() < deadline:  # two hanging workers and two finished assets
        lib_file = lib_dir / "library.json"
        finished = len(json.loads(lib_file.read_text())["assets"]) if lib_file.exists() else 0
        if len(list(pids.iterdir())) == 2 and finished == 2:
            return proc, lib_dir, pids
        assert proc.poll() is None, proc.communicate()[0].decode()
        time.sleep(0.1)
    proc.kill()
    pytest.fail(f"the build did not reach its hanging assets: {proc.communicate()[0].decode()}")


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie is dead, only not reaped yet by whoever adopted it


def _all_gone(pids: list[int], within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if not any(_running(p) for p in pids):
            return True
        time.sleep(0.05)
    return False


def test_killing_the_build_kills_its_workers(tmp_path):
    proc, lib_dir, pid_dir = _start_build(tmp_path)
    workers = [int(p.name) for p in pid_dir.iterdir()]
    assert all(_running(p) for p in workers)
    proc.send_signal(signal.SIGKILL)
    proc.wait(60)
    try:
        assert _all_gone(workers, within_s=120)  # they die with the build (they would sleep 600 s)
    finally:
        for p in workers:  # never leave a sleeper behind, even when the test fails
            if _running(p):
                os.kill(p, signal.SIGKILL)
    # a killed build cannot clean up (two half-built assets, three worker scratch folders): the next build does
    assert len(_hidden(lib_dir)) == 5
    build_library(f"folder:{tmp_path / 'src'}", lib_dir, limit=0, progress=False)
    assert not _hidden(lib_dir)


def test_an_interrupted_build_stops_its_workers_and_keeps_what_finished(tmp_path):
    proc, lib_dir, pid_dir = _start_build(tmp_path)
    workers = [int(p.name) for p in pid_dir.iterdir()]
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=300)[0].decode()
    try:
        assert proc.returncode == 130, out
        assert time.monotonic() - t0 < 120  # it stopped its workers: it did not wait for their 600 s
        assert _all_gone(workers, within_s=120)
    finally:
        for p in workers:
            if _running(p):
                os.kill(p, signal.SIGKILL)
    assert not _hidden(lib_dir)
    lib = Library.open(lib_dir)
    assert sorted(e["source_id"] for e in lib) == ["box/b000.obj", "box/b001.obj"]
    assert json.loads((lib_dir / "rejected.json").read_text()) == {}  # interrupted assets are not rejected
