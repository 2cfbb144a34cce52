"""Export folders (safetensors + config.json, ONNX) and training checkpoints: round trips and clear errors."""
from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from training.checkpoint_file import (
    CheckpointError,
    checkpoint_path,
    latest_checkpoint,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from posenet.export import (EXPORT_VERSION, ExportedModelError, ExportError, export, file_sha256, load_exported,
                            read_export_config)
from posenet.models import create_model, list_models

ROOT = Path(__file__).resolve().parents[2]
EXTRA = {
    "crop_ratio": 1.2,
    "normalisers": {"rgb": {"mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0]}, "xyz": {"scale": "object_radius"}},
    "data_manifest_hash": "0123456789abcdef",
    "note": "kept under extra",
}


def _seeded(name: str, **args):
    torch.manual_seed(0)
    return create_model(name, **args)


def _outputs(model, inputs):
    with torch.no_grad():
        out = model(*inputs)
    return out if isinstance(out, dict) else {"scores": out}


def _inputs(model, seed: int = 1):
    return model.example_inputs(2, generator=torch.Generator().manual_seed(seed))


def _train_a_little(model, steps: int = 1):
    """Move BN statistics and weights away from their initial values."""
    opt = torch.optim.SGD(model.parameters(), lr=0.01)
    model.train()
    for i in range(steps):
        out = model(*_inputs(model, seed=10 + i))
        loss = sum(v.square().sum() for v in out.values()) if isinstance(out, dict) else out.square().sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A slightly trained small refiner and its export folder (copy it before changing files)."""
    model = _train_a_little(_seeded("refiner_small"))
    out = export(model, tmp_path_factory.mktemp("export") / "refiner", EXTRA)
    return model, out


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def _rewrite_weights(folder: Path, state: dict) -> None:
    """Replace the weights and record their new hash, so only the content check can object."""
    save_file(state, str(folder / "model.safetensors"))
    cfg = json.loads((folder / "config.json").read_text())
    cfg["weights"]["sha256"] = file_sha256(folder / "model.safetensors")
    (folder / "config.json").write_text(json.dumps(cfg))


def _edit_config(folder: Path, edit) -> None:
    cfg = json.loads((folder / "config.json").read_text())
    edit(cfg)
    (folder / "config.json").write_text(json.dumps(cfg))


# ------------------------------------------------------------------ export / load round trip
@pytest.mark.parametrize("name", list_models())
def test_export_load_round_trip_gives_identical_outputs(name, tmp_path):
    args = {} if "small" in name else {"input_size": 64}  # paper layers, fewer tokens: same mechanism, 6x faster
    model = _seeded(name, **args).eval()
    out = export(model, tmp_path / name, EXTRA)
    loaded = load_exported(out)
    assert type(loaded) is type(model) and not loaded.training
    x = _inputs(model)
    a, b = _outputs(model, x), _outputs(loaded, x)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_config_json_describes_the_network(exported):
    model, out = exported
    cfg = read_export_config(out)
    assert cfg["version"] == EXPORT_VERSION and cfg["architecture"] == "refiner"
    assert cfg["arguments"] == model.args
    assert cfg["input"] == {"size": [96, 96], "channels": 6, "crop_ratio": 1.2, "normalisers": EXTRA["normalisers"],
                            "render_backend": "warp", "profile": "fpsynth"}
    assert cfg["rotation_representation"] == "axis_angle_tanh"
    assert cfg["pose_update"]["max_rotation_rad"] == pytest.approx(np.radians(20.0))
    assert cfg["training_data"] == {"manifest_hash": "0123456789abcdef"}
    assert cfg["weights"]["num_parameters"] == sum(p.numel() for p in model.parameters())
    assert cfg["weights"]["sha256"] == file_sha256(out / "model.safetensors")
    assert cfg["extra"] == {"note": "kept under extra"}
    assert cfg["onnx"] is None and not (out / "model.onnx").exists()
    # load_file reads it without any of our code: plain tensors, no wrapper prefixes
    assert set(load_file(str(out / "model.safetensors"))) == set(model.state_dict())


def test_export_requires_the_extra_config(tmp_path):
    model = _seeded("ranker_small")
    with pytest.raises(ExportError, match=r"extra_config lacks \['normalisers', 'data_manifest_hash'\]"):
        export(model, tmp_path / "x", {"crop_ratio": 1.1})
    assert not (tmp_path / "x" / "config.json").exists()


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.slow] if n.endswith(("_paper", "_foundationpose"))
                                               else []) for n in list_models()])  # paper-size networks: slow
def test_onnx_matches_pytorch(name, tmp_path):
    import onnxruntime as ort

    model = _train_a_little(_seeded(name))
    out = export(model, tmp_path / name, EXTRA, onnx=True)
    cfg = read_export_config(out)
    assert cfg["onnx"]["max_abs_diff"] < 1e-4
    # Independent check with a batch size (and K) not used by the exporter.
    x = model.example_inputs(4, generator=torch.Generator().manual_seed(3),
                             **({"k": 5} if model.role == "ranker" else {}))
    sess = ort.InferenceSession(str(out / "model.onnx"), providers=["CPUExecutionProvider"])
    got = sess.run(None, {n: t.numpy() for n, t in zip(model.input_names, x)})
    ref = _outputs(model, x)
    for name_out, g in zip(model.output_names, got):
        assert g.shape == tuple(ref[name_out].shape)
        assert float((torch.from_numpy(g) - ref[name_out]).abs().max()) < 1e-4
    assert not model.training  # export left the mode as it was


# ------------------------------------------------------------------ load_exported refuses what does not fit
def test_corrupted_weights_file_is_named(exported, tmp_path):
    d = _copy(exported[1], tmp_path)
    w = d / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside a tensor
    w.write_bytes(bytes(data))
    with pytest.raises(ExportedModelError, match=r"model\.safetensors: corrupted or replaced: SHA-256"):
        load_exported(d)


def test_unreadable_weights_file_is_named(exported, tmp_path):
    d = _copy(exported[1], tmp_path)
    w = d / "model.safetensors"
    w.write_bytes(w.read_bytes()[:100])  # truncated, and the config's hash updated to match
    _edit_config(d, lambda c: c["weights"].update(sha256=file_sha256(w)))
    with pytest.raises(ExportedModelError, match=r"model\.safetensors: not a readable safetensors file"):
        load_exported(d)


def test_config_weight_mismatches_are_listed(exported, tmp_path):
    d = _copy(exported[1], tmp_path)
    _edit_config(d, lambda c: c["arguments"].update(width=0.5))
    with pytest.raises(ExportedModelError, match=r"model\.safetensors vs .*config\.json: .*shape mismatch.*encoder\."):
        load_exported(d)

    d = _copy(exported[1], tmp_path / "b")
    state = load_file(str(d / "model.safetensors"))
    state.pop("rot_head.out.weight")
    state["extra_head.weight"] = torch.zeros(3)
    _rewrite_weights(d, state)
    with pytest.raises(ExportedModelError, match=r"1 missing key\(s\) \[rot_head\.out\.weight\]; "
                                                 r"1 unexpected key\(s\) \[extra_head\.weight\]"):
        load_exported(d)


def test_bad_config_fields_are_named(exported, tmp_path):
    cases = [
        (lambda c: c.update(version=EXPORT_VERSION + 1), r"format version 2, but this code reads version 1"),
        (lambda c: c.update(architecture="detector"), r"'architecture' 'detector' is not one of"),
        (lambda c: c["arguments"].update(depth=3), r"'arguments' do not build a refiner: .*depth"),
        (lambda c: c.update(format="other"), r"'format' must be 'fpsynth.model'"),
    ]
    for i, (edit, message) in enumerate(cases):
        d = _copy(exported[1], tmp_path / str(i))
        _edit_config(d, edit)
        with pytest.raises(ExportedModelError, match=r"config\.json: " + message):
            load_exported(d)
    (d / "config.json").write_text("{not json")
    with pytest.raises(ExportedModelError, match=r"config\.json: not valid JSON"):
        load_exported(d)
    (d / "config.json").unlink()
    with pytest.raises(ExportedModelError, match=r"config\.json: not found"):
        load_exported(d)


# ------------------------------------------------------------------ training checkpoints
class _Opaque:
    """Not a tensor or plain container: weights_only loading must refuse it."""


def test_checkpoint_restores_states_and_rng(tmp_path):
    model = _seeded("refiner_small", input_size=32)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=1, gamma=0.5)
    out = model(*_inputs(model))
    (out["dt"].square().sum() + out["w"].square().sum()).backward()
    opt.step()
    sched.step()
    gen = np.random.default_rng(5)
    gen.random(3)
    saved_model = {k: v.clone() for k, v in model.state_dict().items()}
    saved_exp_avg = [opt.state[p]["exp_avg"].clone() for p in model.parameters()]
    path = save_checkpoint(tmp_path / "ck" / "step_00000007.pt", model, 7, optimizer=opt, scheduler=sched,
                           extra=EXTRA, generators={"data": gen})
    assert [p.name for p in path.parent.iterdir()] == ["step_00000007.pt"]  # atomic: no temporary left
    draws = (random.random(), np.random.random(), torch.rand(3), gen.random(2))

    fresh = create_model("refiner_small", input_size=32)
    opt2 = torch.optim.Adam(fresh.parameters(), lr=1e-3)
    sched2 = torch.optim.lr_scheduler.StepLR(opt2, step_size=1, gamma=0.5)
    gen2 = np.random.default_rng(999)
    ckpt = load_checkpoint(path, fresh, optimizer=opt2, scheduler=sched2, generators={"data": gen2})
    again = (random.random(), np.random.random(), torch.rand(3), gen2.random(2))
    assert draws[0] == again[0] and draws[1] == again[1]
    assert torch.equal(draws[2], again[2]) and np.array_equal(draws[3], again[3])
    assert ckpt["step"] == 7 and ckpt["extra"] == EXTRA and ckpt["model_name"] == "refiner"
    for k, v in fresh.state_dict().items():
        assert torch.equal(v, saved_model[k]), k
    for p, m in zip(fresh.parameters(), saved_exp_avg):
        assert torch.equal(opt2.state[p]["exp_avg"], m)
    assert sched2.last_epoch == 1 and opt2.param_groups[0]["lr"] == pytest.approx(5e-4)
    with pytest.raises(CheckpointError, match="no saved state for generator 'aug'"):
        load_checkpoint(path, generators={"aug": np.random.default_rng(0)})


def test_checkpoint_names_and_latest(tmp_path):
    model = _seeded("ranker_small", input_size=32)
    assert latest_checkpoint(tmp_path) is None and latest_checkpoint(tmp_path / "none") is None
    for step in (5, 100, 12):
        save_checkpoint(checkpoint_path(tmp_path, step), model, step)
    (tmp_path / "step_notes.pt").write_text("not a checkpoint")
    assert latest_checkpoint(tmp_path) == tmp_path / "step_00000100.pt"
    rebuilt = model_from_checkpoint(latest_checkpoint(tmp_path))
    x = _inputs(model)
    assert torch.equal(_outputs(model.eval(), x)["scores"], _outputs(rebuilt.eval(), x)["scores"])


def test_checkpoint_unwraps_and_strips_prefixes(tmp_path):
    model = _seeded("refiner_small", input_size=32)

    class Compiled(torch.nn.Module):  # what torch.compile looks like from outside: ._orig_mod
        def __init__(self, m):
            super().__init__()
            self._orig_mod = m

    path = save_checkpoint(tmp_path / "a.pt", Compiled(model), 1)
    ckpt = torch.load(path, weights_only=True)
    assert set(ckpt["model"]) == set(model.state_dict())
    ckpt["model"] = {f"module.{k}": v for k, v in ckpt["model"].items()}  # as DDP's state_dict would have it
    torch.save(ckpt, tmp_path / "b.pt")
    target = create_model("refiner_small", input_size=32)
    load_checkpoint(tmp_path / "b.pt", Compiled(target), restore_rng=False)
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in target.state_dict().items())


def test_bad_checkpoints_give_clear_errors(tmp_path):
    model = _seeded("refiner_small", input_size=32)
    path = save_checkpoint(tmp_path / "good.pt", model, 3)
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(CheckpointError, match=r"truncated\.pt: not a readable torch checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match=r"good\.pt: holds refiner\(.*width=0\.25.*\), but the model given is "
                                              r"refiner\(.*width=0\.5"):
        load_checkpoint(path, create_model("refiner_small", input_size=32, width=0.5))
    torch.save({"model": model.state_dict()}, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match=r"partial\.pt: missing key\(s\) \['format_version', 'model_name'"):
        load_checkpoint(tmp_path / "partial.pt")
    ckpt = torch.load(path, weights_only=True)
    ckpt["extra"] = {"obj": _Opaque()}
    torch.save(ckpt, tmp_path / "opaque.pt")
    with pytest.raises(CheckpointError, match=r"opaque\.pt: holds objects that weights_only loading refuses"):
        load_checkpoint(tmp_path / "opaque.pt")
    with pytest.raises(CheckpointError, match="has no optimizer state"):
        load_checkpoint(path, optimizer=torch.optim.SGD(model.parameters(), lr=0.1))
    with pytest.raises(TypeError, match=r"extra\['cfg'\]\['x'\] is a _Opaque"):
        save_checkpoint(tmp_path / "c.pt", model, 1, extra={"cfg": {"x": _Opaque()}})
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "missing.pt")


# ------------------------------------------------------------------ pipelines/export.py
def test_export_cli_from_checkpoint(tmp_path, capsys):
    from pipelines import export as cli

    model = _train_a_little(_seeded("refiner_small"))
    ck = save_checkpoint(tmp_path / "step_00000042.pt", model, 42, extra=EXTRA)
    assert cli.main(["--checkpoint", str(ck), "--out", str(tmp_path / "out")]) == 0
    assert "exported refiner" in capsys.readouterr().out
    loaded = load_exported(tmp_path / "out")
    x = _inputs(model)
    a, b = _outputs(model, x), _outputs(loaded, x)
    assert torch.equal(a["dt"], b["dt"]) and torch.equal(a["w"], b["w"])
    cfg = read_export_config(tmp_path / "out")
    assert cfg["extra"] == {"note": "kept under extra", "checkpoint_step": 42}

    ck2 = save_checkpoint(tmp_path / "no_extra.pt", model, 1)
    assert cli.main(["--checkpoint", str(ck2), "--out", str(tmp_path / "out2")]) == 2
    assert "extra_config lacks ['crop_ratio', 'normalisers', 'data_manifest_hash']" in capsys.readouterr().err
