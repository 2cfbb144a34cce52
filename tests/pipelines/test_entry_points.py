"""Every entry point in ``pipelines/`` refuses a bad choice, an unknown option or key and a value of the wrong type
the same way: exit status 2, one line ``error: ...`` naming it, one ``hint: ...``, no traceback, nothing written,
and before any heavy work (each case here runs in well under a second)."""
from __future__ import annotations

import importlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from geometry.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
D = "{tmp}"  # an empty folder; every case is refused before it is read

# (entry point, what is wrong, argv, words of the error line)
CASES = [
    ("augment_textures", "key", ["--assets", D, "bogus.key=1"], "bad override in ['bogus.key=1']"),
    ("augment_textures", "type", ["--assets", D, "--variants", "abc"], "argument --variants: expected an integer"),
    ("augment_textures", "option", ["--assets", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("bop_recipe", "choice", ["--bop", D, "--out", D, "--models", "bogus"], "argument --models: invalid choice"),
    ("bop_recipe", "option", ["--bop", D, "--out", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("bop_recipe", "type", ["--bop", D, "--out", D, "--scenes", "abc"], "argument --scenes: expected an integer"),
    ("dataset_tools", "choice", ["bogus"], "argument command: invalid choice: 'bogus'"),
    ("dataset_tools", "option", ["split", "--dataset", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("dataset_tools", "type", ["split", "--dataset", D, "--val-fraction", "abc"], "argument --val-fraction"),
    ("demo", "option", ["--bogus"], "unrecognized arguments: --bogus"),
    ("demo", "type", ["--train-scenes", "abc"], "argument --train-scenes: expected an integer"),
    ("evaluate", "option", ["--dataset", D, "--refiner", D, "--ranker", D, "--out", D, "--bogus"],
     "unrecognized arguments: --bogus"),
    ("evaluate", "type", ["--dataset", D, "--refiner", D, "--ranker", D, "--out", D, "--max-targets", "abc"],
     "argument --max-targets: expected an integer"),
    ("export", "option", ["--checkpoint", D, "--out", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("generate", "choice", ["--scenes", "1", "--dataset", D, "--split", "bogus"], "argument --split: invalid choice"),
    ("generate", "choice", ["--scenes", "1", "--dataset", D, "--preset", "bogus"], "--preset: unknown preset 'bogus'"),
    ("generate", "key", ["--scenes", "1", "--dataset", D, "render.bogus=1"], "unknown key render.bogus"),
    ("generate", "type", ["--scenes", "abc", "--dataset", D], "argument --scenes: expected an integer"),
    ("generate", "option", ["--scenes", "1", "--out", D], "unrecognized arguments: --out"),
    ("import_foundationpose", "option", ["--out", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("inspect_data", "choice", ["bogus"], "argument command: invalid choice: 'bogus'"),
    ("inspect_data", "option", ["dataset", "--dataset", D, "--out", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("inspect_data", "type", ["dataset", "--dataset", D, "--out", D, "--n", "abc"], "argument --n: expected an integer"),
    ("inspect_data", "option", ["dataset", D, "--out", D], "required: --dataset"),  # the dataset is --dataset DIR
    ("learning_benchmark", "option", ["--bogus"], "unrecognized arguments: --bogus"),
    ("learning_benchmark", "type", ["--train-scenes", "abc"], "argument --train-scenes: expected an integer"),
    ("make_references", "choice", ["--assets", D, "--asset", "a", "--out", D, "--preset", "bogus"],
     "--preset: unknown preset 'bogus'"),
    ("make_references", "key", ["--assets", D, "--asset", "a", "--out", D, "render.bogus=1"], "unknown key render.bogus"),
    ("make_references", "type", ["--assets", D, "--asset", "a", "--out", D, "--views", "abc"], "argument --views"),
    ("plot_curves", "option", [D + "/metrics.jsonl", "--out", D + "/c.png", "--bogus"], "unrecognized arguments"),
    ("plot_curves", "option", [D + "/metrics.jsonl"], "the following arguments are required: --out"),
    ("prepare_assets", "choice", ["--models", "bogus"], "argument --models: invalid choice"),
    ("prepare_assets", "choice", ["--source", "bogus:x", "--assets", D], "unknown asset source 'bogus:x'"),
    ("prepare_assets", "option", ["--assets", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("prepare_assets", "option", ["--out", D], "the following arguments are required: --assets"),
    ("prepare_assets", "type", ["--limit", "abc"], "argument --limit: expected an integer"),
    ("reconstruct", "choice", ["--refs", D, "--out", D, "--device", "bogus"], "argument --device: expected cpu"),
    ("reconstruct", "option", ["--refs", D, "--out", D, "--bogus"], "unrecognized arguments: --bogus"),
    ("reconstruct", "type", ["--refs", D, "--out", D, "--steps", "abc"], "argument --steps: expected an integer"),
]


@pytest.mark.parametrize("tool, wrong, argv, words", CASES, ids=[f"{c[0]}-{c[1]}-{i}" for i, c in enumerate(CASES)])
def test_a_bad_option_is_one_error_line_and_a_hint_with_exit_status_2(tool, wrong, argv, words, tmp_path, capsys):
    main = importlib.import_module(f"pipelines.{tool}").main
    t0 = time.monotonic()
    rc = main([a.replace(D, str(tmp_path)) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 2 and err[0].startswith("error: ") and words in err[0] and err[1].startswith("hint: "), err
    assert list(tmp_path.iterdir()) == [] and time.monotonic() - t0 < 5.0


def test_every_entry_point_has_its_cases():
    tools = {p.stem for p in (ROOT / "pipelines").glob("*.py")
             if "\ndef main(" in p.read_text() and p.stem != "train"}
    assert tools == {c[0] for c in CASES}


@pytest.mark.parametrize("override, words, hint", [
    ("stage=bogus", "stage=bogus: configs/stage/ has no option 'bogus'", "choose one of stage=e2e, stage=rank"),
    ("model=bogus", "model=bogus: configs/model/ has no option 'bogus'", "model=small"),
    ("trainer.bogus=1", "unknown key trainer.bogus (in the override trainer.bogus=1)", "+trainer.bogus=VALUE"),
    ("stage=[a", "cannot read the override", "key=value"),
])
def test_train_composes_its_config_first_so_hydras_errors_are_user_errors(override, words, hint):
    from pipelines.train import check_overrides

    with pytest.raises(ConfigError, match=r"^" + words.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")
                       ) as err:
        check_overrides([override, "data.root=/nonexistent"])
    assert hint in err.value.hint
    check_overrides(["stage=rank", "model=small", "--cfg", "job"])  # a good command composes
    check_overrides(["-m", "stage=refine,rank"])  # sweeps are Hydra's to expand


@pytest.mark.parametrize("override, words", [("stage=bogus", "configs/stage/ has no option 'bogus'"),
                                             ("trainer.max_steps=abc", "trainer.max_steps='abc': expected an integer")])
def test_train_exits_2_with_one_line_and_a_hint(override, words, tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "pipelines" / "train.py"), override, f"data.root={tmp_path}",
                        f"out={tmp_path / 'run'}"], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and lines[-2].startswith("error: ") and words in lines[-2], r.stderr
    assert lines[-1].startswith("hint: ") and "Traceback" not in r.stderr
