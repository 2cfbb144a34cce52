"""Training, export and evaluation that never surprise: user errors are one line naming the key or file, checked
before anything runs; checkpoints carry a weights checksum; shards are checked against their index; a run says
what it trains on, what it loaded and how far it is; export names the other network of an e2e run."""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dataset.shards import ShardIndex, write_shard
from geometry.errors import ConfigError, DataError, UserError
from tests.training.test_train import SHRINK, cfg_for
from training.checkpoint_file import CheckpointError, read_checkpoint, save_checkpoint
from training.config import DEFAULT_DATA_ROOT
from dataset.integrity import check_dataset
from posenet.export import ExportError, export, load_exported
from posenet.models import create_model
from training.checkpoint_export import export_checkpoint
from training.train import train

ROOT = Path(__file__).resolve().parents[2]
EXTRA = {"crop_ratio": 1.2, "normalisers": {"rgb": {"mean": [0.0] * 3, "std": [1.0] * 3}}, "data_manifest_hash": "x"}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text, text
    return text


def fake_dataset(root: Path, samples: int = 3) -> Path:
    """A folder that passes the dataset checks up to the shards: manifest, models/, one shard and its index."""
    (root / "models").mkdir(parents=True)
    (root / "dataset.json").write_text("{}")
    keys = [f"000000_{v:06d}" for v in range(samples)]
    shard = root / "shards" / "train-000000.tar"
    write_shard(shard, [{"__key__": k, "meta.json": b"{}" * 200, "rgb.jpg": b"\xff" * 3000} for k in keys])
    index = ShardIndex()
    index.add(shard.name, keys, size=shard.stat().st_size)
    index.save(root / "shards")
    return root


# ------------------------------------------------------------------ config values
@pytest.mark.parametrize("override, key", [
    ("trainer.max_steps=abc", "trainer.max_steps='abc'"), ("trainer.steps_per_epoch=0", "trainer.steps_per_epoch=0"),
    ("trainer.checkpoint_every=-3", "trainer.checkpoint_every=-3"), ("trainer.log_every=1.5", "trainer.log_every=1.5"),
    ("trainer.val_every=x", "trainer.val_every='x'"), ("data.batch_size=0", "data.batch_size=0"),
    ("trainer.optimizer.lr=fast", "trainer.optimizer.lr='fast'"), ("stage.epochs=-1", "stage.epochs=-1"),
    ("resume=yes", "resume='yes'"), ("trainer.device=gpu", "trainer.device='gpu'"),
    ("data.render.backend=nvdiffrast", "data.render.backend='nvdiffrast'"), ("data.profile=fp", "data.profile='fp'"),
])
def test_bad_config_values_are_one_line_errors_before_anything_runs(override, key, tmp_path):
    cfg = cfg_for(tmp_path, tmp_path / "no_dataset_needed", "run", override)
    with pytest.raises(ConfigError) as exc:
        train(cfg)
    assert _one_line(exc).startswith(key + ": expected ") and exc.value.hint
    assert not (tmp_path / "run").exists()


def test_several_bad_values_are_named_in_one_line(tmp_path):
    cfg = cfg_for(tmp_path, tmp_path, "run", "trainer.max_steps=abc", "data.batch_size=0")
    with pytest.raises(ConfigError) as exc:
        train(cfg)
    text = _one_line(exc)
    assert "trainer.max_steps='abc': expected an integer >= 1 or null" in text
    assert "data.batch_size=0: expected an integer >= 1" in text


# ------------------------------------------------------------------ datasets and shards
def test_dataset_problems_are_one_line_errors(tmp_path):
    with pytest.raises(DataError, match=r"data.root=.*nowhere: no such folder"):
        check_dataset(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="the folder is empty"):
        check_dataset(tmp_path / "empty")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(DataError, match=r"not a dataset: dataset.json not found"):
        check_dataset(tmp_path / "other")
    ds = fake_dataset(tmp_path / "ds")
    summary = check_dataset(ds)
    assert summary.views == 3 and summary.shards == ("train-000000.tar",) and "1 shard, 3 views" in summary.describe()
    with pytest.raises(DataError) as exc:
        check_dataset(ds, "val-*.tar")
    assert "no shards match" in _one_line(exc) and "data.shards.pattern='val-*.tar'" in str(exc.value)
    assert "train-000000.tar" in str(exc.value)
    (ds / "shards" / "index.json").unlink()
    with pytest.raises(DataError) as exc:
        check_dataset(ds)
    assert "shards/index.json not found" in _one_line(exc) and "dataset_tools.py reindex" in exc.value.hint
    (ds / "shards" / "train-000000.tar").unlink()
    with pytest.raises(DataError, match="no shards"):
        check_dataset(ds)


def test_a_truncated_shard_stops_training_before_the_first_step(tmp_path):
    ds = fake_dataset(tmp_path / "ds")
    shard = ds / "shards" / "train-000000.tar"
    size = shard.stat().st_size
    shard.write_bytes(shard.read_bytes()[: size // 2])
    with pytest.raises(DataError) as exc:
        train(cfg_for(tmp_path, ds, "run", "trainer.max_steps=2"))
    text = _one_line(exc)
    assert text.startswith(f"{shard}: index.json says 3 samples, {size} bytes; the file has {size // 2} bytes")
    assert "truncated" in text and not (tmp_path / "run" / "checkpoints").exists()
    # An index without sizes (older datasets): the tar's member listing finds cuts inside a member, between
    # samples and between the fields of one sample (each sample here: 2 members of 512 + 512 and 512 + 3072 bytes).
    index = json.loads((ds / "shards" / "index.json").read_text())
    del index["shards"][shard.name]["size"]
    (ds / "shards" / "index.json").write_text(json.dumps(index))
    fake_dataset(tmp_path / "intact")
    whole = (tmp_path / "intact" / "shards" / shard.name).read_bytes()
    for cut, problem in ((9000, "says 3 samples; the file has 9000 bytes and is unreadable after 2 sample(s) "
                                "(unexpected end of data)"),
                         (5000, "says 3 samples; the file holds 1 samples"),
                         (10240, "sample '000000_000002' has fields ['meta.json'], the first sample ['meta.json', "
                                 "'rgb.jpg']")):
        shard.write_bytes(whole[:cut])
        with pytest.raises(DataError) as exc:
            check_dataset(ds)
        assert problem in _one_line(exc)


def test_no_data_root_and_no_default_folder_says_how_to_make_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=[*SHRINK, f"out={tmp_path / 'run'}"])
    with pytest.raises(ConfigError) as exc:
        train(cfg)
    assert "data.root is not set and the default out/dataset" in _one_line(exc)
    assert "python pipelines/generate.py --scenes 1000" in exc.value.hint


def test_default_root_matches_generate():
    from datagen.generate import DEFAULT_DATASET

    assert DEFAULT_DATA_ROOT == DEFAULT_DATASET


def test_train_cli_prints_one_line_and_exits_2(tmp_path):
    """Hydra entry point: a user error is two lines (error, hint) and exit 2; --debug shows the traceback."""
    cmd = [sys.executable, str(ROOT / "pipelines" / "train.py"), "stage=refine", "trainer.max_steps=abc",
           f"out={tmp_path / 'run'}"]
    env = {**os.environ, "FPSYNTH_DEBUG": "0", "PYTHONPATH": str(ROOT)}
    r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        "error: trainer.max_steps='abc': expected an integer >= 1 or null (null: stage.epochs x "
        "trainer.steps_per_epoch)", "hint: the keys and what they mean: configs/trainer/default.yaml"]
    r = subprocess.run(cmd + ["--debug"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "Traceback" in r.stderr and "ConfigError" in r.stderr


# ------------------------------------------------------------------ what a run says
def test_default_dataset_first_line_init_and_progress_lines(dataset, tmp_path, monkeypatch, caplog):
    """No data.root: out/dataset of the working directory. The first line names dataset, views, stage, networks and
    steps; init.refiner is confirmed; progress=false logs step/max, loss, lr, samples/s and ETA every log_every."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "dataset").symlink_to(dataset, target_is_directory=True)
    first = cfg_for(tmp_path, dataset, "first")
    from training.networks import build_networks

    init = save_checkpoint(tmp_path / "init.pt", build_networks(first, ["refiner"])["refiner"], 7,
                           extra={"stage": "refine"})
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=[*SHRINK, f"out={tmp_path / 'run'}", "trainer.max_steps=2",
                                          "trainer.log_every=1", f"init.refiner={init}"])
    caplog.set_level(logging.INFO, logger="training")
    train(cfg)
    lines = [r.getMessage() for r in caplog.records if r.name.startswith("training")]
    views = sum(e["count"] for e in json.loads((dataset / "shards" / "index.json").read_text())["shards"].values())
    assert lines[0] == (f"stage refine: training refiner on {dataset.resolve()} (2 shards, {views} views) for 2 steps "
                        "(trainer.max_steps), batch 4, on cpu")
    assert f"init.refiner: refiner weights from {init} (step 7 of stage refine)" in lines
    steps = [x for x in lines if x.startswith("step ")]
    assert [x.split()[1] for x in steps] == ["1/2", "2/2"]
    assert all(" loss " in x and " lr " in x and "samples/s" in x and " ETA " in x for x in steps)
    assert read_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")["extra"]["data_root"] == str(dataset.resolve())


# ------------------------------------------------------------------ checkpoint integrity and export
def _flip_bytes_inside(path: Path, tensor: torch.Tensor, n: int = 64) -> None:
    """Overwrite ``n`` bytes in the middle of ``tensor``'s stored bytes in a torch zip (found by content)."""
    data = bytearray(path.read_bytes())
    raw = tensor.detach().contiguous().numpy().tobytes()
    at = data.find(raw)
    assert at > 0 and data.find(raw, at + 1) < 0, "the tensor's bytes must occur once in the file"
    mid = at + len(raw) // 2
    data[mid:mid + n] = bytes(b ^ 0x5A for b in data[mid:mid + n])
    path.write_bytes(bytes(data))


def test_flipped_weight_bytes_are_caught_and_export_refuses(tmp_path):
    torch.manual_seed(0)
    model = create_model("refiner_small", input_size=32)
    path = save_checkpoint(tmp_path / "step_00000003.pt", model, 3, extra=EXTRA)
    assert read_checkpoint(path)["model_sha256"]
    name, weight = max(model.state_dict().items(), key=lambda kv: kv[1].numel())
    _flip_bytes_inside(path, weight)
    torch.load(path, weights_only=True)  # torch itself does not notice
    with pytest.raises(CheckpointError) as exc:
        export_checkpoint(path, tmp_path / "out")
    assert _one_line(exc) == f"{path}: model weights do not match their checksum: the file is corrupted"
    assert not (tmp_path / "out").exists()


def test_random_bytes_text_and_empty_files_are_one_line_checkpoint_errors(tmp_path):
    (tmp_path / "random.pt").write_bytes(os.urandom(4096))
    (tmp_path / "notes.pt").write_text("step 500 looked good\nuse lr 2e-4\n")
    (tmp_path / "empty.pt").write_bytes(b"")
    for name, what in (("random.pt", "it starts with bytes"), ("notes.pt", "a text file starting 'step 500"),
                       ("empty.pt", "the file is empty")):
        with pytest.raises(CheckpointError) as exc:
            export_checkpoint(tmp_path / name, tmp_path / "out")
        assert _one_line(exc).startswith(f"{tmp_path / name}: not a torch checkpoint: {what}")
    with pytest.raises(CheckpointError, match="checkpoint not found") as exc:
        export_checkpoint(tmp_path / "missing.pt", tmp_path / "out")
    assert isinstance(exc.value, FileNotFoundError) and isinstance(exc.value, UserError)


def test_old_checkpoints_without_a_checksum_load_with_a_warning(tmp_path, caplog):
    model = create_model("refiner_small", input_size=32)
    path = save_checkpoint(tmp_path / "old.pt", model, 1, extra=EXTRA)
    ckpt = torch.load(path, weights_only=True)
    del ckpt["model_sha256"]
    torch.save(ckpt, path)
    with caplog.at_level(logging.WARNING, logger="training.checkpoint_file"):
        assert read_checkpoint(path)["step"] == 1
    assert "no weights checksum" in caplog.text
    export_checkpoint(path, tmp_path / "out")


def test_export_refuses_non_finite_weights_naming_the_tensor(tmp_path):
    model = create_model("refiner_small", input_size=32)
    name = next(k for k, v in model.state_dict().items() if v.is_floating_point() and v.numel() > 4)
    with torch.no_grad():
        model.state_dict()[name].view(-1)[:3] = float("nan")
    with pytest.raises(ExportError, match=rf"weight tensor '{name}' holds 3 non-finite value\(s\)") as exc:
        export(model, tmp_path / "direct", EXTRA)
    _one_line(exc)
    path = save_checkpoint(tmp_path / "diverged.pt", model, 9, extra=EXTRA)  # its checksum is fine: NaN was saved
    with pytest.raises(ExportError, match=rf"diverged\.pt: weight tensor '{name}' holds 3 non-finite"):
        export_checkpoint(path, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_export_of_an_e2e_run_names_the_ranker_and_all_exports_both(tmp_path, capsys):
    """An e2e run's layout (training.train): refiner in checkpoints/, ranker in checkpoints/ranker/, same step."""
    ck = tmp_path / "run" / "checkpoints"
    extra = {**EXTRA, "stage": "e2e", "config": {"stage": {"name": "e2e"}}}
    torch.manual_seed(0)
    for name, folder in (("refiner", ck), ("ranker", ck / "ranker")):
        net = create_model(name, width=0.125, input_size=32)
        for file in ("step_00000002.pt", "last.pt"):
            save_checkpoint(folder / file, net, 2, extra={**extra, "network": name})
    from pipelines import export as cli

    assert cli.main(["--checkpoint", str(ck / "last.pt"), "--out", str(tmp_path / "one")]) == 0
    out = capsys.readouterr().out
    assert "exported refiner" in out and f"note: this run also trained a ranker: {ck / 'ranker' / 'last.pt'}" in out
    assert "--all" in out and load_exported(tmp_path / "one").architecture == "refiner"
    assert cli.main(["--checkpoint", str(ck / "last.pt"), "--out", str(tmp_path / "both"), "--all"]) == 0
    assert {load_exported(tmp_path / "both" / n).architecture for n in ("refiner", "ranker")} == {"refiner", "ranker"}
    # From the ranker's file, --all finds the refiner too; a missing partner is named.
    (ck / "step_00000002.pt").unlink()
    from training.checkpoint_export import export_run

    with pytest.raises(ExportError, match=r"step_00000002\.pt: the refiner checkpoint of this run is missing"):
        export_run(ck / "ranker" / "step_00000002.pt", tmp_path / "three")
