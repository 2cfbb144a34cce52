"""The whole pipeline on a tiny library: entries, resume, recorded failures and fallbacks, contact sheet, CLI."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from assets.library import Library
from textures import augment_library, contact_sheet, load_config, variant_key, variant_seed
from textures.augment import FAILURES_FILE
from textures.llm_template import template_description
from textures.variants import template_id
from textures.vocabulary import VOCAB_VERSION

REPO = Path(__file__).resolve().parents[2]


def _cfg(*extra):
    return load_config(["texture.resolution=32", "variants=2", *extra])


class FakeLLM:
    """Counts calls; answers with ``answer(tag, seed)``, which may raise."""

    name, model = "fake", "fake-1"

    def __init__(self, answer=lambda tag, seed: f"A matte {['red', 'blue', 'green'][seed % 3]} plastic {tag}."):
        self.answer, self.calls = answer, 0

    def complete(self, prompt, *, system="", tag="", seed=0):
        self.calls += 1
        return self.answer(tag, seed)


def test_variants_become_library_entries(tiny_library):
    cfg = _cfg()
    summary = augment_library(tiny_library, cfg, progress=False)
    assert (summary.made, summary.failed, summary.existing, summary.planned) == (6, 0, 0, 6)
    lib = Library.open(tiny_library)
    originals = lib.keys(originals_only=True)
    assert len(originals) == 3 and len(lib) == 9
    tid = template_id("appearance", cfg.prompts.level1.appearance, cfg.prompts.level2)
    for orig in originals:
        o = lib.assets[orig]
        variants = lib.variants_of(orig)
        assert len(variants) == 2
        assert len({lib.assets[k]["description"] for k in variants}) == 2
        for k in variants:
            e = lib.assets[k]
            i = e["variant_index"]
            assert e["seed"] == variant_seed(0, orig, i)
            assert k == variant_key(orig, "template", VOCAB_VERSION, tid, "procedural", e["seed"]) and len(k) == 16
            assert e["source"] == "texture_variant" and e["variant_of"] == orig
            assert (e["category"], e["split"], e["symmetries"]) == (o["category"], o["split"], o["symmetries"])
            assert e["symmetries_geometric_only"] is True
            assert e["files"]["collision"] == o["files"]["collision"]
            assert e["uv_source"] == ("xatlas" if o["category"] == "can" else "asset")
            assert e["description"] == template_description(o["category"], e["seed"]) and e["fallback"] is None
            assert e["prompt"] == cfg.prompts.level1.appearance.replace("{tag}", o["category"])
            assert e["texture_prompt"].startswith(e["description"])
            assert (e["llm_backend"], e["llm_model"], e["texture_backend"]) == ("template", VOCAB_VERSION,
                                                                               "procedural")
            assert set(e["pbr"]) == {"roughness", "metallic"}
            assert e["files"]["visual"] == f"assets/{k}/visual.obj"
            mesh = trimesh.load(lib.path(k, "visual"), force="mesh", process=False)
            assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
            tex = np.asarray(Image.open(lib.path(k, "texture")).convert("RGB"))
            assert np.array_equal(np.asarray(mesh.visual.material.image.convert("RGB")), tex)
            assert tex.shape == (32, 32, 3)
    assert json.loads((tiny_library / FAILURES_FILE).read_text()) == {}


def test_rerun_resumes_and_uses_the_cache(tiny_library):
    llm = FakeLLM()
    first = augment_library(tiny_library, _cfg(), llm=llm, progress=False)
    assert first.made == 6 and llm.calls == 6 and first.llm_calls == 6
    before = (tiny_library / "library.json").read_text()
    again = augment_library(tiny_library, _cfg(), llm=llm, progress=False)
    assert (again.made, again.existing, llm.calls) == (0, 6, 6)
    assert (tiny_library / "library.json").read_text() == before
    # more variants: only the new ones are made, and only they ask the model
    more = augment_library(tiny_library, _cfg("variants=3"), llm=llm, progress=False)
    assert (more.made, more.existing, llm.calls) == (3, 6, 9)
    # a variant lost from the library is rebuilt from the cached answer, without a model call
    lib = Library.open(tiny_library)
    lost = lib.variants_of(lib.keys(originals_only=True)[0])[0]
    description = lib.assets.pop(lost)["description"]
    lib.save()
    redo = augment_library(tiny_library, _cfg("variants=3"), llm=llm, progress=False)
    assert (redo.made, redo.cache_hits, redo.llm_calls, llm.calls) == (1, 1, 0, 9)
    assert Library.open(tiny_library).assets[lost]["description"] == description


def test_failing_asset_is_recorded_and_the_others_finish(tiny_library):
    lib = Library.open(tiny_library)
    (box,) = [k for k in lib.keys() if lib.assets[k]["category"] == "box"]
    visual = lib.path(box, "visual")
    good = visual.read_text()
    visual.write_text("this is not an OBJ file\n")
    summary = augment_library(tiny_library, _cfg("workers=2"), progress=False)
    assert (summary.made, summary.failed) == (4, 2)
    failures = json.loads((tiny_library / FAILURES_FILE).read_text())
    assert len(failures) == 2 and {f["original"] for f in failures.values()} == {box}
    assert all(f["stage"] == "texture" for f in failures.values())
    lib = Library.open(tiny_library)
    assert lib.variants_of(box) == [] and len(lib) == 3 + 4
    # fixed asset: the next run retries exactly the failed variants and clears the record
    visual.write_text(good)
    retry = augment_library(tiny_library, _cfg(), progress=False)
    assert (retry.made, retry.existing, retry.failed) == (2, 4, 0)
    assert json.loads((tiny_library / FAILURES_FILE).read_text()) == {}


def test_failing_answers_and_fallbacks_are_recorded(tiny_library):
    def answer(tag, seed):
        if tag == "ball":
            raise ConnectionError("endpoint down")
        return "I'm sorry, I cannot describe objects." if tag == "can" else f"A glossy red plastic {tag}."

    summary = augment_library(tiny_library, _cfg(), llm=FakeLLM(answer), progress=False)
    assert (summary.made, summary.failed, summary.fallbacks) == (4, 2, 2)
    lib = Library.open(tiny_library)
    failures = json.loads((tiny_library / FAILURES_FILE).read_text())
    assert {f["stage"] for f in failures.values()} == {"describe"}
    assert all("endpoint down" in f["error"] for f in failures.values())
    for k in lib.keys():
        e = lib.assets[k]
        if e.get("variant_of") and e["category"] == "can":
            assert e["fallback"].startswith("refusal") and e["llm_backend"] == "fake"
            assert e["description"] == template_description("can", e["seed"])
        elif e.get("variant_of"):
            assert e["fallback"] is None and e["description"] == "A glossy red plastic box."


def test_contact_sheet(tiny_library, tmp_path):
    augment_library(tiny_library, _cfg(), progress=False)
    lib = Library.open(tiny_library)
    out = contact_sheet(lib, lib.keys(originals_only=True), tmp_path / "sheet.png", cell_px=100)
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[1] == 3 * 100 and img.shape[0] == 3 * 145     # 3 assets x (original + 2)
    assert img.std() > 20                                                        # not blank


def test_cli_is_a_thin_wrapper(tiny_library, capsys):
    from pipelines import augment_textures as cli

    rc = cli.main(["--assets", str(tiny_library), "--variants", "1", "--limit", "2", "--no-progress",
                   "texture.resolution=16"])
    assert rc == 0
    assert "made: 2" in capsys.readouterr().out
    assert len(Library.open(tiny_library)) == 3 + 2


def test_variant_models_carry_their_texture(tiny_library, tmp_path):
    """A dataset's BOP model of a texture variant has the variant's UVs and texture, although the decimated
    copy it shares with its original has no UVs, so hypothesis renders look like what Blender rendered."""
    from datagen.catalogue import build_catalogue
    from datagen.runs.models import ModelWriter
    from dataset.models import model_file_name
    from dataset.ply import read_ply_model

    augment_library(tiny_library, _cfg(), progress=False)
    lib = Library.open(tiny_library)
    catalogue = build_catalogue(lib, None, 0, 1, (0.2, 0.2))
    models = tmp_path / "ds" / "models"
    ModelWriter(tmp_path / "ds", lib, catalogue).ensure([e.obj_id for e in catalogue])
    extents, variants = {}, 0
    for e in catalogue:
        v, _, uv, tex = read_ply_model(models / model_file_name(e.obj_id))
        extents.setdefault(e.original_key, []).append(v.max(0) - v.min(0))
        if e.asset_key == e.original_key:
            assert (uv is None) == (lib.path(e.asset_key, "texture") is None)
            continue
        variants += 1
        assert uv is not None and tex is not None
        written = np.asarray(Image.open(models / tex).convert("RGB"))
        assert np.array_equal(written, np.asarray(Image.open(lib.path(e.asset_key, "texture")).convert("RGB")))
    assert variants == 6
    for ext in extents.values():  # the variants' meshes have their original's size and shape
        np.testing.assert_allclose(ext, [ext[0]] * len(ext), rtol=1e-5)
