"""Generation on shared machines: workers die with their parent, SIGTERM stops and resumes cleanly, exit
statuses say what happened, and a bad option or override is refused before anything is written.

The command-line tests run ``pipelines/generate.py`` as a subprocess on the tiny scenes of ``tests/conftest.py``
(``TINY``, seed 5, every split: the scenes of the shared ``dataset`` fixture). Where a worker must still be
running when its parent goes, its scene renders at 640x480 with 512 samples (tens of seconds), so a worker
that survived would still be there when the test looks.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from datagen.config import CONFIG_DIR, _BOUNDS, _base_leaves, load_generate_config, validate_generate_config
from dataset.layout import DatasetLayout
from geometry.errors import ConfigError

from tests.conftest import TINY

ROOT = Path(__file__).resolve().parents[2]
LABEL_FILES = ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")
SLOW_RENDER = ["image.width=640", "image.height=480", "render.samples=1000000", "render.adaptive_threshold=0"]
"""For the tests that stop a run mid-scene: a render no machine finishes before the test stops it (6e11 samples,
hours of a CPU core; about 35 CPU-s took 512 adaptive samples on this VM), so its scene cannot be done first."""
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find workers")
several_runs = pytest.mark.timeout(1800)
"""For the tests that start Blender runs one after another: a minute or two on idle cores, far longer on a
shared machine (their waits are bounded one by one, more generously than the suite's 600 s a test)."""


# ------------------------------------------------------------------------------------------- helpers
def _cli_args(out: Path, library: Path, scenes: int, *extra: str) -> list[str]:
    return [sys.executable, str(ROOT / "pipelines" / "generate.py"), "--scenes", str(scenes), "--dataset", str(out),
            "--assets", str(library), "--preset", "fast", "--split", "all", "--seed", "5", *extra]


def _failing_cli_args(kill_scene: int, out: Path, library: Path, scenes: int, *extra: str,
                      fault: str = "--kill-scenes") -> list[str]:
    """``pipelines/generate.py`` whose run's worker of scene ``kill_scene`` dies by SIGKILL (tests/datagen/faults.py;
    with ``fault="--hang-scenes"`` it hangs at the scene's start instead)."""
    cli = _cli_args(out, library, scenes, *extra)
    return [sys.executable, "-m", "tests.datagen.faults", "generate", fault, str(kill_scene), "--", *cli[2:]]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FPSYNTH_")}
    env["PYTHONPATH"] = str(ROOT)
    return env | extra


def _run(args: list[str], timeout: float = 480, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=_env(**env), cwd=str(ROOT))


def _start(args: list[str], **env: str) -> subprocess.Popen:
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(**env),
                            cwd=str(ROOT))


def _workers(out: Path, sid: int | None = None) -> list[int]:
    """Pids of live scene worker processes serving ``out`` (``datagen.worker`` or the faulty one of
    tests/datagen/faults.py; only the one that holds scene ``sid``'s lock, if given: the worker rendering it);
    zombies have an empty cmdline, so they do not count."""
    where = str(out).encode()
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if (b"datagen.worker" in cmd or b"tests.datagen.faults" in cmd) and any(where == c for c in cmd):
            pids.append(int(d.name))
    if sid is not None:
        holder = (out / ".work" / "locks" / f"{sid:06d}.lock")
        words = holder.read_text().split() if holder.exists() else []
        pids = [p for p in pids if len(words) == 2 and words[1] == str(p) and not _lock_is_free(out, sid)]
    return pids


def _group_leaders(pids: list[int]) -> list[int]:
    """Those of ``pids`` that lead their process group: the workers themselves, not their reapers (a worker's
    reaper, forked from it, has its command line; it ends by the SIGKILL to the group, a moment after)."""
    leaders = []
    for p in pids:
        try:
            if int(Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[2]) == p:
                leaders.append(p)
        except OSError:  # gone meanwhile
            pass
    return leaders


def _children(pid: int) -> list[int]:
    """Pids of the live processes whose parent is ``pid``."""
    kids = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
        except OSError:  # gone meanwhile
            pass
    return kids


def _exiting_in_groups(pgids: list[int]) -> list[int]:
    """Pids of the processes in the process groups ``pgids`` (a worker leads its own: the worker, its reaper, what
    Blender started) that have a thread yet to finish exiting.

    Only once every thread of a process has finished are its files closed, its locks with them. A killed worker
    leaves the list of :func:`_workers` sooner (its command line is gone with its memory, which is freed first),
    and a busy machine may keep its threads exiting for a while after that."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            tasks = [(t / "stat").read_text() for t in (d / "task").iterdir()]
        except OSError:  # gone meanwhile
            continue
        if int(stat.rsplit(")", 1)[1].split()[2]) in pgids \
                and any(t.rsplit(")", 1)[1].split()[0] not in ("Z", "X") for t in tasks):
            pids.append(int(d.name))
    return pids


def _wait_for(condition, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    t_end = time.monotonic() + timeout
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the run ended (exit {proc.returncode}) before {what}: {proc.stderr.read()[-2000:]}")
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.1)


def _rendering(out: Path, sid: int) -> bool:
    """The worker of scene ``sid`` has built its scene (the log shows its imports): physics, then rendering."""
    log = out / ".work" / "logs" / f"{sid:06d}.log"
    return bool(_workers(out)) and log.exists() and "OBJ import" in log.read_text(errors="replace")


def _result_ok(out: Path, sid: int) -> bool:
    path = out / ".work" / "results" / f"{sid:06d}.json"
    try:
        return json.loads(path.read_text()).get("status") == "ok"
    except (OSError, ValueError):
        return False


def _lock_is_free(out: Path, sid: int) -> bool:
    fd = os.open(out / ".work" / "locks" / f"{sid:06d}.lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    finally:
        os.close(fd)


@pytest.fixture
def reap():
    """Processes a test started: killed at the end whatever happened (the run, never anything else)."""
    procs: list[subprocess.Popen] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.communicate()


# --------------------------------------------------------------------------------- config validation
def test_presets_and_test_overrides_validate():
    for preset in ("paper", "fast"):
        validate_generate_config(load_generate_config(preset))
    assert load_generate_config("fast", TINY).image.width == 128
    cfg = load_generate_config("paper", ["dome.hdr_dir=null", "objects.max_assets=3", "physics.max_seconds=8",
                                         "writer.scene_timeout_s=1.5"])
    assert cfg.objects.max_assets == 3 and cfg.physics.max_seconds == 8  # floats accept integers


def test_every_numeric_leaf_has_bounds():
    """A new key in paper.yaml needs its bounds in datagen/config.py, or it would go unchecked."""
    numeric = [k for k, v in _base_leaves().items()
               if (isinstance(v, (int, float)) and not isinstance(v, bool))
               or (isinstance(v, list) and isinstance(v[0], (int, float)))]
    assert sorted(k for k in numeric if k not in _BOUNDS) == []
    assert sorted(k for k in _BOUNDS if k not in _base_leaves()) == []


@pytest.mark.parametrize("override, words", [
    ("render.samples=abc", ["render.samples", "'abc'", "integer >= 1"]),
    ("render.samples=0", ["render.samples", "got 0"]),
    ("render.samples=2.5", ["render.samples", "2.5"]),
    ("objects.count=12", ["objects.count", "got 12", "range [min, max] of integers", "objects.count=[12,12]"]),
    ("objects.count=[9,3]", ["objects.count", "[9, 3]", "min <= max"]),
    ("objects.count=[0,3]", ["objects.count", ">= 1"]),
    ("objects.count=[5.5,7]", ["objects.count", "integers"]),
    ("objects.size=[0,0.1]", ["objects.size", "> 0"]),
    ("objects.variant_ratio=1.5", ["objects.variant_ratio", "in [0, 1]"]),
    ("objects.max_assets=0", ["objects.max_assets", "null or an integer >= 1"]),
    ("image.width=8", ["image.width", ">= 16"]),
    ("physics.fps=0", ["physics.fps", ">= 1"]),
    ("physics.min_seconds=99", ["physics.min_seconds", "physics.max_seconds"]),
    ("writer.scenes_per_shard=0", ["writer.scenes_per_shard", ">= 1"]),
    ("writer.scene_timeout_s=0", ["writer.scene_timeout_s", "> 0"]),
    ("render.rgb_format=tif", ["render.rgb_format", "'tif'", "jpg, png"]),
    ("render.denoise=maybe", ["render.denoise", "true or false"]),
    ("lights.types=[point,laser]", ["lights.types", "'laser'", "point, area, spot"]),
    ("cameras.fx=[.inf,900]", ["cameras.fx", "inf"]),
    ("dome.hdr_dir=3", ["dome.hdr_dir", "null or a folder"]),
    ("render.nonexistent=3", ["bad override", "render.nonexistent"]),
    ("rendr.samples=3", ["rendr.samples", "did you mean render.samples"]),
    ("image=5", ["image", "section"]),
    ("render.samples", ["render.samples", "key=value"]),
])
def test_a_bad_override_is_one_line_naming_key_and_value(override, words):
    with pytest.raises(ConfigError) as err:
        load_generate_config("fast", [override])
    message = str(err.value)
    assert "\n" not in message
    for w in words:
        assert w in message, (override, message)


def test_a_bad_preset_file_is_refused(monkeypatch, tmp_path):
    import datagen.config as config

    (tmp_path / "generate").mkdir()
    shutil.copy(CONFIG_DIR / "generate" / "paper.yaml", tmp_path / "generate" / "paper.yaml")
    (tmp_path / "generate" / "odd.yaml").write_text("render: {samples: 4, sample: 3}\n")
    monkeypatch.setattr(config, "CONFIG_DIR", tmp_path)
    with pytest.raises(ConfigError, match=r"render\.sample: unknown config key \(did you mean render\.samples\?\)"):
        load_generate_config("odd")
    with pytest.raises(ConfigError, match="unknown preset 'nope'; expected one of odd, paper"):
        load_generate_config("nope")
    with pytest.raises(ConfigError, match="render.samples: expected an integer >= 1, got -1"):
        validate_generate_config(OmegaConf.merge(load_generate_config("paper"), {"render": {"samples": -1}}))


@pytest.mark.parametrize("kwargs, words", [
    ({"n_scenes": -3}, ["--scenes", "-3", ">= 1"]),
    ({"n_scenes": 0}, ["--scenes", ">= 1"]),
    ({"start": -1}, ["--start", "-1", ">= 0"]),
    ({"workers": 0}, ["--workers", ">= 1"]),
    ({"seed": -2}, ["--seed", ">= 0"]),
    ({"split": "test"}, ["--split", "'test'"]),
    ({"overrides": ["render.samples=abc"]}, ["render.samples", "'abc'"]),
    ({"overrides": ["dome.hdr_dir=/nonexistent/hdrs"]}, ["dome.hdr_dir", "/nonexistent/hdrs"]),
    ({"assets": "/nonexistent/library"}, ["--assets", "/nonexistent/library"]),
])
def test_generate_dataset_checks_its_options_before_writing(kwargs, words, tmp_path):
    from datagen.generate import generate_dataset

    args = {"n_scenes": 1, "assets": tmp_path / "no-library-needed", "preset": "fast", "overrides": TINY,
            "split": None, "progress": False} | kwargs
    with pytest.raises(ConfigError) as err:
        generate_dataset(tmp_path / "out" / "d", **args)
    for w in words:
        assert w in str(err.value), str(err.value)
    assert not (tmp_path / "out").exists()


def test_a_split_without_assets_is_refused_before_writing(tmp_path):
    """The catalogue is drawn before the folder exists: a library with no asset in the split leaves nothing."""
    from assets import build_library
    from assets.sources import SourceAsset
    from datagen.generate import generate_dataset

    lib = tmp_path / "lib"  # one asset, in train (val_fraction 0)
    build_library([SourceAsset("builtin", "procedural/box/0000", "box", "MIT", procedural=("box", 0))], lib,
                  workers=1, val_fraction=0.0, progress=False)
    with pytest.raises(ConfigError, match="has no assets in split 'val'"):
        generate_dataset(tmp_path / "out", 1, assets=lib, preset="fast", overrides=TINY, split="val",
                         progress=False)
    assert not (tmp_path / "out").exists()


def test_a_library_with_hulls_of_an_older_decomposition_is_used_with_a_warning_that_says_how_to_rebuild(tmp_path):
    """Libraries built before the hulls held the surface still work, but their objects can rest sunk into the
    platform: generate says which library and how to replace it; a library of this code is silent."""
    import warnings

    from assets import build_library
    from assets.library import Library
    from assets.sources import SourceAsset
    from datagen.generate import generate_dataset

    lib = tmp_path / "lib"  # one non-convex asset, in train (val_fraction 0): the val run is refused cheaply
    build_library([SourceAsset("builtin", "procedural/mug/0000", "mug", "MIT", procedural=("mug", 0))], lib,
                  workers=1, val_fraction=0.0, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning from a current library
        with pytest.raises(ConfigError, match="has no assets in split 'val'"):
            generate_dataset(tmp_path / "out", 1, assets=lib, split="val", progress=False)
    library = Library.open(lib)
    for entry in library:
        entry["decomposition"].pop("version")  # as written before decomposition version 2
    library.save()
    with pytest.warns(UserWarning, match=rf"1 of 1 assets in {lib}.* older convex decomposition.*new folder"):
        with pytest.raises(ConfigError, match="has no assets in split 'val'"):
            generate_dataset(tmp_path / "out", 1, assets=lib, split="val", progress=False)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------ the command line (Blender)
@pytest.mark.blender
@several_runs
def test_bad_options_write_nothing_and_the_corrected_command_works(tiny_library, tmp_path):
    out = tmp_path / "ds"
    cases = [(["render.samples=abc"], "error: render.samples: expected an integer >= 1, got 'abc'"),
             (["objects.count=12"], "error: objects.count: expected a range [min, max] of integers >= 1 with "
                                    "min <= max, got 12 (for exactly 12 objects use objects.count=[12,12])"),
             (["render.nonexistent=3"], "error: bad override render.nonexistent=3: unknown key render.nonexistent"),
             (["--scenes", "-3"], "argument --scenes: expected an integer >= 1, got -3"),
             (["--start", "-1"], "argument --start: expected an integer >= 0, got -1")]
    for extra, line in cases:
        r = _run(_cli_args(out, tiny_library, 1, *TINY, *extra))
        *_, last, hint = r.stderr.strip().splitlines()  # the error, then its hint
        assert r.returncode == 2 and line in last and hint.startswith("hint: "), (extra, r.stderr)
        assert "Traceback" not in r.stderr
        assert not out.exists(), extra
    r = _run(_cli_args(out, tiny_library, 1, *TINY))
    assert r.returncode == 0, r.stderr
    assert "1 generated now" in r.stdout and _result_ok(out, 0)
    manifest = (out / "dataset.json").read_bytes()
    r = _run(_cli_args(out, tiny_library, 1, *TINY, "render.samples=8"))  # another config: refused, untouched
    assert r.returncode == 2 and "different config (render.samples: 8 here, 4 in the dataset)" in r.stderr, r.stderr
    assert (out / "dataset.json").read_bytes() == manifest


_LOCK_HOLDER = """
import fcntl, os, socket, sys, time
from datagen.worker import _fork_group_reaper
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)  # a scene's lock, as a one-scene worker is started with
ours, theirs = socket.socketpair()  # a job socket
_fork_group_reaper()
print("ready", flush=True)
time.sleep(3600)
"""


@linux_only
def test_a_workers_reaper_holds_none_of_its_descriptors_so_its_lock_is_free_once_it_is_gone(tmp_path, reap):
    """The reaper a worker forks closes what it inherited (a scene's lock, the job socket that may carry one on
    its way): the lock is free as soon as the worker is gone, not once the reaper has noticed and ended too."""
    lock = tmp_path / "000000.lock"
    worker = subprocess.Popen([sys.executable, "-c", _LOCK_HOLDER, str(lock)], stdout=subprocess.PIPE, text=True,
                              env=_env(), cwd=str(ROOT), start_new_session=True)
    reap.append(worker)
    assert worker.stdout.readline() == "ready\n"
    reaper = _children(worker.pid)
    assert len(reaper) == 1, reaper
    fds = Path(f"/proc/{reaper[0]}/fd")
    _wait_for(lambda: sorted(os.listdir(fds)) == ["0", "1", "2"], 300,
              f"the reaper to close what it inherited (it holds {sorted(os.listdir(fds))})")
    worker.kill()
    worker.wait()  # reaped: its own descriptors are closed
    fd = os.open(lock, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # raises BlockingIOError while anyone holds it
    finally:
        os.close(fd)
    _wait_for(lambda: not _exiting_in_groups([worker.pid]), 300, "the reaper to end with its worker")


@linux_only
@pytest.mark.blender
@several_runs
def test_a_killed_parent_leaves_no_worker_and_no_scratch_folder(tiny_library, tmp_path, reap):
    out, tmp = tmp_path / "ds", tmp_path / "tmp"
    tmp.mkdir()
    parent = _start(_cli_args(out, tiny_library, 2, "--workers", "2", *TINY, *SLOW_RENDER), TMPDIR=str(tmp))
    reap.append(parent)
    _wait_for(lambda: _rendering(out, 0) and len(_workers(out)) >= 2, 300, "two rendering workers", parent)
    time.sleep(1.0)
    workers = _workers(out)  # each worker and its reaper
    assert workers and len(list(tmp.glob("fpsynth_worker_*"))) == 2  # each worker's own TMPDIR
    parent.kill()
    parent.communicate()
    _wait_for(lambda: not _exiting_in_groups(workers), 300,
              f"the workers' process groups {_exiting_in_groups(workers)} to end with their parent")
    assert _workers(out) == []
    results = DatasetLayout(out).result
    assert not results(0).exists() and not results(1).exists()  # killed mid-scene (a survivor would finish it)
    assert _lock_is_free(out, 0) and _lock_is_free(out, 1)  # a re-run may start these scenes again
    assert not list(tmp.iterdir())  # each reaper removed its worker's scratch folder before it ended


@linux_only
@pytest.mark.blender
@several_runs
def test_sigterm_stops_the_run_and_the_same_command_resumes_it(tiny_library, dataset, tmp_path, reap):
    """SIGTERM while scene 1's worker runs (scene 0 finished): exit 143, no worker left; the re-run renders
    scene 1 only, and both scenes' labels are byte for byte those of the uninterrupted ``dataset`` run.

    The stopped run is this command with a worker that hangs as scene 1 starts (tests/datagen/faults.py): a
    tiny scene is done in a moment on a fast machine, maybe before the signal; this one is never done first."""
    out = tmp_path / "ds"
    args = _cli_args(out, tiny_library, 2, "--workers", "1", *TINY)
    run = _start(_failing_cli_args(1, out, tiny_library, 2, "--workers", "1", *TINY, fault="--hang-scenes"))
    reap.append(run)
    _wait_for(lambda: _result_ok(out, 0) and _workers(out, 1), 400, "scene 0 done and scene 1 started", run)
    run.send_signal(signal.SIGTERM)
    _, stderr = run.communicate(timeout=300)
    assert run.returncode == 143 and "stopped by SIGTERM" in stderr, stderr
    assert _group_leaders(_workers(out)) == []  # stopped (and reaped) before the run exited
    _wait_for(lambda: not _workers(out), 300, f"the workers' reapers {_workers(out)} to end")
    assert not _result_ok(out, 1)

    again = _run(args)
    assert again.returncode == 0, again.stderr
    assert "1 already done, 1 generated now, 0 failed" in again.stdout
    for sid in (0, 1):
        for name in LABEL_FILES:
            assert (out / "scenes" / f"{sid:06d}" / name).read_bytes() == \
                (dataset / "scenes" / f"{sid:06d}" / name).read_bytes(), (sid, name)

    # a run with a failed scene exits 1 and says where the reasons are (scene 2's worker kills itself)
    failing = tmp_path / "failing"
    shutil.copytree(out, failing)
    r = _run(_failing_cli_args(2, failing, tiny_library, 3, *TINY))
    assert r.returncode == 1, r.stderr
    assert f"1 of 3 requested scenes failed (reasons in {failing / 'failures.json'})" in r.stderr
    assert list(json.loads((failing / "failures.json").read_text())) == ["000002"]


@pytest.mark.blender
def test_a_scene_whose_old_worker_still_runs_is_not_started_again(tiny_library, tmp_path):
    """A worker still holding its scene's lock (here: this test) keeps the re-run from starting a second one."""
    out = tmp_path / "ds"
    lock = out / ".work" / "locks" / "000000.lock"
    lock.parent.mkdir(parents=True)
    lock.write_text("otherhost 4242\n")
    with open(lock, "r+") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        r = _run(_cli_args(out, tiny_library, 1, *TINY))
    assert r.returncode == 1, r.stderr
    reason = json.loads((out / "failures.json").read_text())["000000"]
    assert "an earlier worker (pid 4242 on otherhost) is still running this scene" in reason
    assert not (out / ".work" / "logs" / "000000.log").exists()  # no worker was started
    assert not (out / ".work" / "specs" / "000000.json").exists()


@linux_only
@pytest.mark.blender
@several_runs
def test_sigterm_stops_a_ray_run(tiny_library, tmp_path, reap):
    pytest.importorskip("ray")
    out = tmp_path / "ds"
    run = _start(_cli_args(out, tiny_library, 1, "--ray", "local", *TINY, *SLOW_RENDER))
    reap.append(run)
    _wait_for(lambda: _rendering(out, 0), 400, "the Ray task's worker rendering", run)
    run.send_signal(signal.SIGTERM)
    _, stderr = run.communicate(timeout=300)
    assert run.returncode == 143 and "stopped by SIGTERM" in stderr, stderr
    _wait_for(lambda: not _workers(out), 300, "no worker left")
    assert not _result_ok(out, 0)  # stopped mid-scene (a worker that outlived the run would finish it)



def test_local_workers_render_with_twice_their_share_of_the_cores_at_most_all():
    from datagen.generate import local_render_threads

    assert [local_render_threads(2, w) for w in (1, 2, 3)] == [2, 2, 1]
    assert [local_render_threads(16, w) for w in (1, 4, 16, 64)] == [16, 8, 2, 1]
    assert local_render_threads(1, 1) == 1
