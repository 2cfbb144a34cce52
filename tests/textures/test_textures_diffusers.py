"""The ``diffusers`` backend with a tiny, randomly initialised Stable Diffusion pipeline built and saved here."""
from __future__ import annotations

import numpy as np
import pytest

diffusers = pytest.importorskip("diffusers")
transformers = pytest.importorskip("transformers")
torch = pytest.importorskip("torch")

from textures import build_texture_backend  # noqa: E402
from textures.diffusion import make_seamless  # noqa: E402


def _tokenizer():
    from tokenizers import Tokenizer, models, pre_tokenizers
    words = "a red blue white glossy ceramic mug with stripes texture seamless flat lighting".split()
    vocab = {w: i for i, w in enumerate(["[UNK]", "[PAD]", "[BOS]", "[EOS]"] + words)}
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    return transformers.PreTrainedTokenizerFast(tokenizer_object=tok, unk_token="[UNK]", pad_token="[PAD]",
                                                bos_token="[BOS]", eos_token="[EOS]", model_max_length=16)


@pytest.fixture(scope="module")
def tiny_sd(tmp_path_factory):
    torch.manual_seed(0)
    unet = diffusers.UNet2DConditionModel(
        sample_size=16, in_channels=4, out_channels=4, layers_per_block=1, block_out_channels=(16, 32),
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"), up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=16, attention_head_dim=4, norm_num_groups=8)
    vae = diffusers.AutoencoderKL(
        in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(16, 32), layers_per_block=1,
        down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2, norm_num_groups=8,
        sample_size=32)
    tokenizer = _tokenizer()
    text_encoder = transformers.CLIPTextModel(transformers.CLIPTextConfig(
        vocab_size=len(tokenizer), hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
        max_position_embeddings=16, bos_token_id=2, eos_token_id=3, pad_token_id=1, projection_dim=16))
    pipe = diffusers.StableDiffusionPipeline(
        vae=vae, text_encoder=text_encoder, tokenizer=tokenizer, unet=unet,
        scheduler=diffusers.DDIMScheduler(num_train_timesteps=50, steps_offset=1, clip_sample=False),
        safety_checker=None, feature_extractor=None, requires_safety_checker=False)
    out = tmp_path_factory.mktemp("tiny-sd")
    pipe.save_pretrained(out)
    return out


def _backend(model_dir, **kw):
    cfg = {"model_dir": str(model_dir), "steps": 2, "size": 32, "guidance_scale": 2.0, "device": "cpu"}
    cfg.update(kw)
    return build_texture_backend("diffusers", cfg, resolution=24)


def test_diffusers_backend_is_seeded_and_sized(tiny_sd):
    b = _backend(tiny_sd)
    n_conv = sum(isinstance(m, torch.nn.Conv2d) for mod in (b.pipe.unet, b.pipe.vae) for m in mod.modules())
    assert b.n_circular == n_conv > 0
    d = "A glossy red ceramic mug with white stripes."
    t1 = b.synthesize(d + " seamless texture", d, 3)
    t2 = b.synthesize(d + " seamless texture", d, 3)
    t3 = b.synthesize(d + " seamless texture", d, 4)
    assert t1.image.shape == (24, 24, 3) and t1.image.dtype == np.uint8
    assert np.array_equal(t1.image, t2.image) and not np.array_equal(t1.image, t3.image)
    assert t1.metallic == 0.0 and 0.0 < t1.roughness < 0.5          # glossy ceramic, from the description


def test_circular_padding_makes_the_decoder_tile(tiny_sd):
    """With circular padding the VAE decoder commutes with shifts on the torus (the image tiles); without, not."""
    vae = diffusers.AutoencoderKL.from_pretrained(tiny_sd / "vae")
    z = torch.randn(1, 4, 8, 8, generator=torch.Generator().manual_seed(0))
    shift = 3                                    # latent pixels; the decoder upsamples x2
    for circular in (True, False):
        make_seamless(vae, enable=circular)
        with torch.no_grad():
            a = vae.decode(torch.roll(z, shift, dims=3)).sample
            b = torch.roll(vae.decode(z).sample, 2 * shift, dims=3)
        err = (a - b).abs().max().item()
        if circular:
            assert err < 1e-4
        else:
            assert err > 1e-3


def test_missing_model_dir_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="model_index.json"):
        _backend(tmp_path)


def test_augment_library_with_diffusers(tiny_library, tiny_sd):
    from assets.library import Library
    from textures import augment_library, load_config
    cfg = load_config(["variants=1", "limit=1", "texture.backend=diffusers", f"texture.diffusers.model_dir={tiny_sd}",
                       "texture.diffusers.steps=1", "texture.diffusers.size=32", "texture.diffusers.device=cpu",
                       "texture.resolution=24"])
    summary = augment_library(tiny_library, cfg, progress=False)
    assert (summary.made, summary.failed) == (1, 0)
    lib = Library.open(tiny_library)
    (key,) = summary.new_keys
    e = lib.assets[key]
    assert e["texture_backend"] == "diffusers" and e["texture_meta"]["seamless"] is True
    from PIL import Image
    assert Image.open(lib.path(key, "texture")).size == (24, 24)
