"""The learning benchmark's (and the demo's) training, export and registration stages, without Blender or training:
a stage is reused only when it was made by the same command from the same inputs; a refine stage trained anew
makes the polish, the ranker, the export and the registration run again (before, a finished polish or ranker of
the old refiner was reused, and the report mixed the two); a run folder started otherwise is moved aside, not
overwritten; an interrupted one is resumed."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from pipelines import learning_benchmark as lb


@pytest.fixture
def bench(tmp_path, monkeypatch):
    """A benchmark folder with fake domains, and fakes of training, export, registration and the report that
    record their calls."""
    out = tmp_path / "bench"
    for name in ("train", "heldout"):
        (out / name / "shards").mkdir(parents=True)
        (out / name / "dataset.json").write_text(json.dumps({"counts": {"scenes": 1}}))
        (out / name / "shards" / "index.json").write_text("{}")
    calls: list[str] = []
    crash = {"after_start": None}

    def train(cmd, check, cwd):
        args = dict(a.split("=", 1) for a in cmd[2:])
        run, steps = Path(args["out"]), int(args["trainer.max_steps"])
        name = run.name
        calls.append(name)
        assert (run / lb.STARTED).is_file()  # written before training starts
        resumed = (run / "checkpoints" / "last.pt").is_file()
        if crash["after_start"] == name:
            (run / "checkpoints").mkdir(exist_ok=True)
            (run / "checkpoints" / "last.pt").write_text("part-way")
            raise subprocess.CalledProcessError(1, cmd)
        (run / "checkpoints").mkdir(exist_ok=True)
        started = json.loads((run / lb.STARTED).read_text())  # weights depend on the command and its inputs
        (run / "checkpoints" / "last.pt").write_text(json.dumps({**started, "resumed": resumed}))
        (run / "metrics.jsonl").write_text(json.dumps({"split": "val", "step": steps}) + "\n")

    def export(refiner, ranker, models, train_dir):
        calls.append("export")
        folders = {"trained": {}, "untrained": {}}
        for kind in folders:
            for name in ("refiner", "ranker"):
                folders[kind][name] = models / kind / name
                folders[kind][name].mkdir(parents=True, exist_ok=True)
                (folders[kind][name] / "config.json").write_text("{}")
        return {**folders, "sha256": {"refiner": refiner.read_text(), "ranker": ranker.read_text()}}

    def evaluate(heldout, models, out_dir, *args):
        calls.append("evaluate")
        return {"trained": {"sha256": models["sha256"]}}

    reports = []
    monkeypatch.setattr(lb, "build_benchmark_library", lambda out_dir, *a, **k: out_dir)
    monkeypatch.setattr(lb, "generate_domains", lambda out_dir, *a, **k: (out_dir / "train", out_dir / "heldout"))
    monkeypatch.setattr(lb.subprocess, "run", train)
    monkeypatch.setattr(lb, "export_models", export)
    monkeypatch.setattr(lb, "evaluate_registration", evaluate)
    monkeypatch.setattr("pipelines.learning_report.write_report",
                        lambda out_dir, train, heldout, results, timings, **k: reports.append(k["refiner"]) or
                        out_dir / "report.md")

    def go(*argv: str) -> list[str]:
        calls.clear()
        args = lb.parser("test", lb.BENCHMARK).parse_args(["--out", str(out), "--refine-steps", "6", "--rank-steps",
                                                           "3", "--polish-steps", "2", *argv])
        assert lb.run(args, "test") == 0
        return list(calls)

    return out, go, crash, reports


def test_the_same_command_reuses_every_stage_and_a_new_refiner_reruns_the_stages_after_it(bench):
    out, go, _, reports = bench
    assert go() == ["refine", "polish", "rank", "export", "evaluate"]
    assert go() == []  # everything reused
    assert reports == ["polish", "polish"]
    assert go("--refine-steps", "9") == ["refine", "polish", "rank", "export", "evaluate"]
    for name in ("refine", "polish", "rank"):  # each run folder started otherwise is kept aside, not trained on
        assert (out / "runs" / f"{name}.stale-1" / "checkpoints" / "last.pt").is_file()
        assert json.loads((out / "runs" / name / "checkpoints" / "last.pt").read_text())["resumed"] is False
    refine = json.loads((out / "runs" / "refine" / "checkpoints" / "last.pt").read_text())
    assert "trainer.max_steps=9" in refine["args"]
    assert go("--refine-steps", "9", "--rank-steps", "4") == ["rank", "export", "evaluate"]  # refiner, polish stay


def test_without_the_polish_the_refine_stage_is_exported_and_reported(bench):
    _, go, _, reports = bench
    go()
    assert go("--polish-steps", "0") == ["export", "evaluate"]
    assert reports[-1] == "refine"


def test_a_training_override_reruns_the_stages_it_reaches(bench):
    _, go, _, _ = bench
    go()
    assert go("trainer.optimizer.lr=1e-4") == ["refine", "polish", "rank", "export", "evaluate"]


def test_an_interrupted_stage_is_resumed_in_its_own_folder(bench):
    out, go, crash, _ = bench
    crash["after_start"] = "polish"
    with pytest.raises(subprocess.CalledProcessError):
        go()
    crash["after_start"] = None
    assert go() == ["polish", "rank", "export", "evaluate"]
    assert json.loads((out / "runs" / "polish" / "checkpoints" / "last.pt").read_text())["resumed"] is True
    assert not (out / "runs" / "polish.stale-1").exists()


def test_a_deleted_run_is_trained_again_with_the_stages_after_it(bench):
    import shutil

    out, go, _, _ = bench
    go()
    shutil.rmtree(out / "runs" / "rank")
    assert go() == ["rank"]  # trained again to the same weights (training is deterministic): the rest stands
    shutil.rmtree(out / "models" / "untrained")
    assert go() == ["export"]


def test_a_finished_run_from_before_stage_records_is_adopted(bench):
    out, go, _, _ = bench
    go()
    for p in (out / "recipe").glob("*.json"):
        p.unlink()
    for name in ("refine", "polish", "rank"):
        (out / "runs" / name / lb.STARTED).unlink()
    assert go() == ["export", "evaluate"]  # the runs finished at these steps: reused as the code before did
