"""FoundationPose's released layout (posenet.released): the key mapping, each of its transforms, runs and their errors.

No released code runs here: the released-layout state dicts are made by the project's own exporter
(``posenet.released.to_released`` / ``write_run``) from networks of the FoundationPose variants, and each transform
is checked on its own against the torch module it stands for (``nn.MultiheadAttention``,
``nn.TransformerEncoderLayer``, a biased convolution before a BatchNorm). The parity with the released code itself
is the opt-in test_foundationpose_parity.py.
"""
from __future__ import annotations

import json
import math

import pytest
import torch
import yaml
from torch import nn

from pipelines import import_foundationpose as cli
from posenet.export import load_exported, read_export_config
from posenet.models import create_model
from posenet.models.blocks import SelfAttention, TransformerLayer
from posenet.models.foundationpose import fixed_positional_embedding
from posenet.pose_update import apply_update, so3_exp
from posenet.released import ReleasedRunError, import_foundationpose, read_run, to_ours, to_released, write_run
from posenet.released.keymap import (ReleasedLayoutError, copy_positional, flip_rotation, fold_conv_bias,
                                     pad_positional, rename_attention, rename_encoder_layer)

TINY = dict(width=0.25, input_size=32)  # 16/32/64/128 channels, 4 x 4 tokens: the same layout, fast


def _tiny(role: str, seed: int = 0) -> nn.Module:
    """A tiny network of the FoundationPose layout with random BatchNorm statistics (so folding is not vacuous)."""
    torch.manual_seed(seed)
    net = create_model("refiner_foundationpose" if role == "refiner" else "ranker_foundationpose", **TINY)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.normal_()
                m.running_var.uniform_(0.5, 2.0)
                m.num_batches_tracked.fill_(7)
    return net.eval()


# ----------------------------------------------------------------------------- the mapping, end to end

@pytest.mark.parametrize("role", ["refiner", "ranker"])
def test_released_layout_round_trips_exactly(role, tmp_path):
    net = _tiny(role)
    ours = net.state_dict()
    released = to_released(ours, role)
    prefix = "encodeA" if role == "refiner" else "encoderA"
    assert f"{prefix}.0.net.0.bias" in released and released["pos_embed.pe"].shape == (1, 400, 128)
    back = to_ours(released, role, 16, "test")
    assert set(back) == set(ours) and all(torch.equal(back[k], ours[k]) for k in ours)
    # Through the files: write_run -> import -> an exported folder with the same weights, outputs and metadata.
    folder = import_foundationpose(tmp_path / "out", **{("refiner" if role == "refiner" else "scorer"):
                                                        write_run(net, tmp_path / "run")})[role]
    loaded = load_exported(folder)
    assert loaded.architecture == net.architecture and loaded.args == net.args
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in ours.items())
    inputs = net.example_inputs(2, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        a, b = net(*inputs), loaded(*inputs)
    for x, y in zip(a.values() if role == "refiner" else [a], b.values() if role == "refiner" else [b]):
        assert torch.equal(x, y)
    cfg = read_export_config(folder)
    assert cfg["input"]["profile"] == "foundationpose" and cfg["licence"]["non_commercial"] is True
    assert cfg["source"]["run"] == "run" and len(cfg["source"]["sha256"]) == 64
    assert cfg["input"]["crop_ratio"] == (1.2 if role == "refiner" else 1.1)
    assert cfg["source"]["config"]["zfar"] == "inf"  # strict JSON: no Infinity in config.json
    json.loads((folder / "config.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))


def test_a_released_key_left_over_or_missing_is_an_error():
    released = to_released(_tiny("ranker").state_dict(), "ranker")
    with pytest.raises(ReleasedLayoutError, match="key 'att_cross.in_proj_bias' of the released ScoreNetMultiPair"):
        to_ours({k: v for k, v in released.items() if k != "att_cross.in_proj_bias"}, "ranker", 16, "F")
    with pytest.raises(ReleasedLayoutError, match="does not have, e.g. \\['extra.weight'\\]"):
        to_ours({**released, "extra.weight": torch.zeros(1)}, "ranker", 16, "F")


# ----------------------------------------------------------------------------- each transform on its own

@pytest.mark.parametrize("train", [False, True])
def test_conv_bias_folds_into_the_batchnorm_running_mean(train):
    torch.manual_seed(0)
    theirs = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1, bias=True), nn.BatchNorm2d(8))
    ours = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1, bias=False), nn.BatchNorm2d(8))
    with torch.no_grad():
        theirs[0].bias.normal_()
        theirs[1].running_mean.normal_()
        theirs[1].running_var.uniform_(0.5, 2.0)
        theirs[1].weight.uniform_(0.5, 1.5)
        ours[0].weight.copy_(theirs[0].weight)
        ours[1].load_state_dict(theirs[1].state_dict())
        ours[1].running_mean.copy_(fold_conv_bias(theirs[0].bias, theirs[1].running_mean))
    x = torch.randn(4, 3, 10, 10)
    theirs.train(train), ours.train(train)
    with torch.no_grad():
        torch.testing.assert_close(ours(x), theirs(x), atol=1e-5, rtol=0)
    # In training mode the batch mean absorbs the bias, and the running means stay exactly b apart.
    torch.testing.assert_close(ours[1].running_mean, theirs[1].running_mean - theirs[0].bias, atol=1e-6, rtol=0)


def test_attention_renames_map_torch_modules_onto_ours():
    torch.manual_seed(0)
    mha = nn.MultiheadAttention(32, 4, batch_first=True).eval()
    mine = SelfAttention(32, 4).eval()
    names = rename_attention("att", "mine")
    mine.load_state_dict({k[len("mine."):]: {f"att.{n}": v for n, v in mha.state_dict().items()}[names[k]]
                          for k in names})
    x = torch.randn(2, 7, 32)
    with torch.no_grad():
        torch.testing.assert_close(mine(x), mha(x, x, x)[0], atol=1e-5, rtol=0)

    layer = nn.TransformerEncoderLayer(32, 4, dim_feedforward=48, batch_first=True).eval()
    ours = TransformerLayer(32, 4, 48).eval()
    theirs = {f"enc.{n}": v for n, v in layer.state_dict().items()}
    names = rename_encoder_layer("enc", "ours")
    assert set(names.values()) == set(theirs)  # every released key of the layer has a name here
    ours.load_state_dict({k[len("ours."):]: theirs[v] for k, v in names.items()})
    with torch.no_grad():
        torch.testing.assert_close(ours(x), layer(x), atol=1e-5, rtol=0)


def test_fixed_positional_buffer_is_the_sinusoid_and_copies_its_first_rows():
    pe = fixed_positional_embedding(400, 16)
    n, i = 37, 3  # pe[n, 2i] = sin(n / 10000^(2i / d)), pe[n, 2i + 1] = cos(...)
    assert float(pe[0, n, 2 * i]) == pytest.approx(math.sin(n / 10000 ** (2 * i / 16)), abs=1e-6)
    assert float(pe[0, n, 2 * i + 1]) == pytest.approx(math.cos(n / 10000 ** (2 * i / 16)), abs=1e-6)
    mine = copy_positional(pe, 144, 16, "F")
    assert mine.shape == (1, 144, 16) and torch.equal(mine, pe[:, :144])
    assert torch.equal(pad_positional(mine), pe)
    with pytest.raises(ReleasedLayoutError, match="not the fixed sinusoidal buffer"):
        copy_positional(torch.rand(1, 400, 16), 144, 16, "F")
    with pytest.raises(ReleasedLayoutError, match=r"must be \(1, >= 400, 16\)"):
        copy_positional(pe[:, :100], 400, 16, "F")
    # The networks of the layout hold it as a fixed buffer (not a parameter: it is not trained).
    net = create_model("refiner_foundationpose", **TINY)
    assert "pos_embed" in dict(net.named_buffers()) and "pos_embed" not in dict(net.named_parameters())


def test_rotation_sign_turns_the_released_transposed_step_into_ours():
    torch.manual_seed(0)
    rot = torch.randn(5, 3, dtype=torch.float64)
    R = so3_exp(torch.randn(5, 3, dtype=torch.float64))
    bound = math.radians(20.0)
    released = so3_exp(torch.tanh(rot) * bound).transpose(-1, -2) @ R  # exp(tanh(rot) * bound)^T @ R
    weight, bias = torch.randn(3, 8), torch.randn(3)
    w_weight, w_bias = flip_rotation(weight, bias)
    feats = torch.randn(5, 8)
    assert torch.equal(feats @ w_weight.T + w_bias, -(feats @ weight.T + bias))  # w = -rot
    R_ours, _ = apply_update(R, torch.zeros(5, 3, dtype=torch.float64), torch.zeros(5, 3, dtype=torch.float64),
                             -rot, 0.05, bound)
    torch.testing.assert_close(R_ours, released, atol=1e-12, rtol=0)
    assert flip_rotation(w_weight, w_bias)[0].equal(weight)


# ----------------------------------------------------------------------------- runs and their errors

@pytest.fixture
def runs(tmp_path):
    return {"refiner": write_run(_tiny("refiner"), tmp_path / "ref"),
            "ranker": write_run(_tiny("ranker"), tmp_path / "sc")}


def _cli(args, capsys) -> tuple[int, str]:
    rc = cli.main(args)
    return rc, capsys.readouterr().err.strip()


def test_command_imports_either_run_alone(runs, tmp_path, capsys):
    assert cli.main(["--scorer", str(runs["ranker"]), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "ScoreNetMultiPair" in out and "non-commercially" in out
    assert (tmp_path / "o" / "ranker" / "model.safetensors").is_file() and not (tmp_path / "o" / "refiner").exists()


def test_bad_runs_are_one_line_naming_the_file(runs, tmp_path, capsys):
    ref, sc = runs["refiner"], runs["ranker"]
    out = str(tmp_path / "out")
    rc, err = _cli(["--refiner", str(sc), "--out", out], capsys)  # a scorer given as refiner
    assert rc == 2 and err.count("\n") == 0
    assert f"{sc / 'model_best.pth'}: holds the released ScoreNetMultiPair" in err and "--scorer" in err
    (ref / "model_best.pth").write_bytes((ref / "model_best.pth").read_bytes()[:5000])  # truncated
    rc, err = _cli(["--refiner", str(ref), "--scorer", str(sc), "--out", out], capsys)
    assert rc == 2 and f"{ref / 'model_best.pth'}: not a readable PyTorch checkpoint" in err
    assert not (tmp_path / "out").exists()  # nothing written, not even the good scorer
    (ref / "model_best.pth").write_text("not a checkpoint")
    rc, err = _cli(["--refiner", str(ref), "--out", out], capsys)
    assert rc == 2 and "not a readable PyTorch checkpoint" in err
    rc, err = _cli(["--refiner", str(tmp_path / "nope"), "--out", out], capsys)
    assert rc == 2 and f"{tmp_path / 'nope'}: not a folder" in err


def test_unknown_configs_are_refused_naming_the_key(runs):
    sc = runs["ranker"]
    cfg_path = sc / "config.yml"
    cfg = yaml.safe_load(cfg_path.read_text())
    for change, message in ((dict(c_in=4), "c_in=4 is not supported"), (dict(use_BN=False), "use_BN=False"),
                            (dict(input_resize=[160, 128]), "input_resize must be a square"),
                            (dict(normalize_xyz=None), "normalize_xyz=False")):
        cfg_path.write_text(yaml.safe_dump({**cfg, **change}))
        with pytest.raises(ReleasedRunError, match=f"{cfg_path}: {message}"):
            read_run(sc)
    cfg_path.write_text("- just\n- a list\n")
    with pytest.raises(ReleasedRunError, match="must be a mapping"):
        read_run(sc)
    ref_cfg = runs["refiner"] / "config.yml"
    cfg = yaml.safe_load(ref_cfg.read_text())
    for change, message in ((dict(rot_rep="6d"), "rot_rep='6d' is not supported"),
                            (dict(trans_rep="deepim"), "trans_rep='deepim'")):
        ref_cfg.write_text(yaml.safe_dump({**cfg, **change}))
        with pytest.raises(ReleasedRunError, match=message):
            read_run(runs["refiner"])
    ref_cfg.write_text(yaml.safe_dump({k: v for k, v in cfg.items() if k != "rot_normalizer"}))
    with pytest.raises(ReleasedRunError, match="'rot_normalizer'.*missing"):
        read_run(runs["refiner"])


class _Opaque:
    pass


def test_weights_only_loading_and_its_escape_hatch(runs, tmp_path):
    ref = runs["refiner"]
    state = torch.load(ref / "model_best.pth", weights_only=True)
    torch.save({**state, "epoch_object": _Opaque()}, ref / "model_best.pth")  # needs full unpickling
    with pytest.raises(ReleasedRunError, match="weights_only=True.*refuses") as err:
        read_run(ref)
    assert "--allow-pickle" in err.value.hint
    run = read_run(ref, allow_pickle=True)  # the caller trusts the file
    assert run.role == "refiner" and run.max_rotation_deg == pytest.approx(20.0)
    torch.save(state["model"], ref / "model_best.pth")  # a bare state dict is a released layout too
    assert read_run(ref).role == "refiner"
