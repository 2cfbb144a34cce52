"""The ``transformers`` backend with a tiny, randomly initialised GPT-2 and a word-level tokenizer built offline."""
from __future__ import annotations

import pytest

transformers = pytest.importorskip("transformers")
tokenizers = pytest.importorskip("tokenizers")

from textures import AnswerCache, build_llm, describe, load_config  # noqa: E402

WORDS = ("a red blue green white black glossy matte ceramic plastic wooden metal mug box can ball with stripes "
         "dots label printed worn scratched new oak steel paper glass and the of describe appearance").split()


@pytest.fixture(scope="module")
def tiny_lm(tmp_path_factory):
    import torch
    from tokenizers import Tokenizer, models, pre_tokenizers

    out = tmp_path_factory.mktemp("tiny-gpt2")
    vocab = {w: i for i, w in enumerate(["[UNK]", "[PAD]", "[EOS]"] + WORDS)}
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    fast = transformers.PreTrainedTokenizerFast(tokenizer_object=tok, unk_token="[UNK]", pad_token="[PAD]",
                                                eos_token="[EOS]")
    fast.save_pretrained(out)
    torch.manual_seed(0)
    config = transformers.GPT2Config(vocab_size=len(vocab), n_positions=256, n_embd=32, n_layer=1, n_head=2,
                                     bos_token_id=2, eos_token_id=2, pad_token_id=1)
    transformers.GPT2LMHeadModel(config).save_pretrained(out)
    return out


def test_transformers_backend_generates_deterministically(tiny_lm):
    llm = build_llm("transformers", {"model_dir": str(tiny_lm), "max_new_tokens": 12, "temperature": 1.0,
                                     "top_p": 1.0})
    assert llm.model == tiny_lm.name
    a = llm.complete("describe a mug", system="", tag="mug", seed=1)
    b = llm.complete("describe a mug", system="", tag="mug", seed=1)
    c = llm.complete("describe a mug", system="", tag="mug", seed=2)
    assert a == b
    assert a != c
    words = a.split()
    assert 1 <= len(words) <= 12 and set(words) <= set(WORDS) | {"[UNK]"}


def test_transformers_answers_are_cached(tiny_lm, tmp_path):
    cfg = {"model_dir": str(tiny_lm), "max_new_tokens": 12}
    template = load_config().prompts.level1.appearance
    cache = AnswerCache(tmp_path)
    first = describe(build_llm("transformers", cfg), "mug", 5, template=template, cache=cache)
    fresh = build_llm("transformers", cfg)
    second = describe(fresh, "mug", 5, template=template, cache=cache)
    assert second.cached and second.raw == first.raw
    assert fresh._loaded is None          # a full cache hit never even loads the weights


def test_transformers_missing_dir_is_a_clear_error(tmp_path):
    with pytest.raises(Exception, match="model_dir"):
        build_llm("transformers", {"model_dir": str(tmp_path / "nope")})


def test_augment_library_with_transformers(tiny_lm, tiny_library):
    from assets.library import Library
    from textures import augment_library
    cfg = load_config(["variants=1", "limit=2", "llm.backend=transformers", f"llm.transformers.model_dir={tiny_lm}",
                       "llm.transformers.max_new_tokens=10", "texture.resolution=16"])
    summary = augment_library(tiny_library, cfg, progress=False)
    assert (summary.made, summary.llm_calls) == (2, 2)
    lib = Library.open(tiny_library)
    for key in summary.new_keys:
        e = lib.assets[key]
        assert (e["llm_backend"], e["llm_model"]) == ("transformers", tiny_lm.name)
        # a random model's word salad is either used as is or replaced with a recorded reason
        assert e["fallback"] is not None or set(e["description"].split()) <= set(WORDS) | {"[UNK]"}
    again = augment_library(tiny_library, cfg, progress=False)
    assert (again.made, again.existing, again.llm_calls) == (0, 2, 0)
