"""The recipe's stage records (``pipelines/recipes/stages.py``) and the BOP recipe's FoundationPose import stage,
without Blender or training: a stage is reused only with the same inputs, a changed one reruns with every stage
whose inputs hold its outputs, a failed one leaves no record; ``--init-foundationpose`` takes released runs or
their import and names what a folder lacks."""
from __future__ import annotations

import json

import pytest

from geometry.errors import ConfigError
from pipelines.recipes.bop import _import_foundationpose
from pipelines.recipes.stages import Stages


def _chain(out, scenes: int, calls: list[str]) -> dict:
    st = Stages(out, log=lambda _: None)

    def generate():
        calls.append("generate")
        return {"dataset": out / "pbr", "scenes": scenes}

    def train():
        calls.append("train")
        return {"steps": 4}

    gen = st.run("generate", {"scenes": scenes}, generate)
    return {"generate": gen, "train": st.run("train", {"data": gen}, train), "times": st.times}


def test_stages_are_reused_with_the_same_inputs_and_rerun_with_the_ones_after_them(tmp_path):
    calls: list[str] = []
    first = _chain(tmp_path, 2, calls)
    assert calls == ["generate", "train"] and first["generate"] == {"dataset": str(tmp_path / "pbr"), "scenes": 2}
    record = json.loads((tmp_path / "recipe" / "generate.json").read_text())
    assert record["key"] == {"scenes": 2} and record["outputs"] == first["generate"] and "finished" in record

    again = _chain(tmp_path, 2, calls)
    assert calls == ["generate", "train"] and again["generate"] == first["generate"]
    assert all(t.reused for t in again["times"].values())

    _chain(tmp_path, 3, calls)  # more scenes: generate's outputs change, so train's inputs do
    assert calls == ["generate", "train"] * 2


def test_a_failed_stage_leaves_no_record_and_runs_again(tmp_path):
    st = Stages(tmp_path, log=lambda _: None)

    def broken():
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        st.run("generate", {"scenes": 2}, broken)
    assert not (tmp_path / "recipe" / "generate.json").exists()
    assert st.run("generate", {"scenes": 2}, lambda: {"ok": True}) == {"ok": True}


def test_init_foundationpose_takes_released_runs_or_their_import(tmp_path):
    import torch

    from posenet.export import read_export_config
    from posenet.models import create_model
    from posenet.released import write_run

    torch.manual_seed(0)
    runs = tmp_path / "weights"
    for arch, name in (("refiner_foundationpose", "2023-10-28-18-33-37"), ("ranker_foundationpose", "2024-01-11-20-02-45")):
        write_run(create_model(arch, width=0.25, input_size=32).eval(), runs / name)
    got = _import_foundationpose(runs, tmp_path / "imported")
    assert {k: read_export_config(v)["input"]["profile"] for k, v in got.items()} == {"refiner": "foundationpose",
                                                                                       "ranker": "foundationpose"}
    assert got["refiner"] != got["ranker"]
    assert _import_foundationpose(tmp_path / "imported", tmp_path / "unused") == got  # an import is taken as it is
    assert not (tmp_path / "unused").exists()

    only = tmp_path / "only_refiner"
    write_run(create_model("refiner_foundationpose", width=0.25, input_size=32).eval(), only / "run")
    with pytest.raises(ConfigError, match=r"holds \['refiner'\] released run\(s\); expected FoundationPose's refiner "
                                          "and scorer"):
        _import_foundationpose(only, tmp_path / "x")
    with pytest.raises(ConfigError, match="holds no released run"):
        _import_foundationpose(tmp_path / "missing", tmp_path / "x")


def test_a_folder_without_the_models_folder_is_refused_before_anything_is_written(tmp_path, capsys):
    from pipelines.bop_recipe import main

    (tmp_path / "bop" / "models").mkdir(parents=True)
    assert main(["--bop", str(tmp_path / "bop"), "--out", str(tmp_path / "out"), "--models", "models_eval"]) == 2
    err = capsys.readouterr().err
    assert "has no models_eval/" in err and "hint: a BOP dataset folder holds models/" in err
    assert not (tmp_path / "out").exists()
