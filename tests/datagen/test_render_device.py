"""render.device: which Cycles device a scene renders on, decided without a GPU (datagen.render_device)."""
from __future__ import annotations

import pytest

from datagen.config import load_generate_config
from datagen.render_device import RenderDevice, choose_device
from geometry.errors import ConfigError

RTX = {"OPTIX": ["NVIDIA RTX A6000"], "CUDA": ["NVIDIA RTX A6000"]}


def test_auto_takes_optix_then_cuda_then_the_cpu():
    assert choose_device("auto", RTX) == RenderDevice("OPTIX", ("NVIDIA RTX A6000",))
    assert choose_device("auto", {"CUDA": ["Tesla V100", "Tesla V100"], "OPTIX": []}).backend == "CUDA"
    assert choose_device("auto", {"HIP": ["AMD Radeon PRO W7900"]}).backend == "HIP"
    cpu = choose_device("auto", {})
    assert cpu == RenderDevice("NONE") and not cpu.is_gpu and cpu.describe() == "CPU"


def test_a_named_backend_is_used_or_refused_naming_what_was_found():
    assert choose_device("cuda", RTX).describe() == "CUDA: NVIDIA RTX A6000"
    assert choose_device("cpu", RTX) == RenderDevice("NONE")
    with pytest.raises(ConfigError, match=r"render.device=optix: Cycles found no OPTIX device \(found no GPU\)"):
        choose_device("optix", {})
    with pytest.raises(ConfigError, match="found CUDA: Tesla T4"):
        choose_device("optix", {"CUDA": ["Tesla T4"]})
    with pytest.raises(ConfigError, match="render.device: expected one of auto, cpu, cuda, optix"):
        choose_device("gpu", RTX)


def test_the_config_key_is_checked_and_reaches_the_spec(tmp_path):
    assert load_generate_config("paper").render.device == "auto"
    assert load_generate_config("fast", ["render.device=cuda"]).render.device == "cuda"
    with pytest.raises(ConfigError, match="render.device: expected one of auto, cpu, cuda, optix, got 'gpu'"):
        load_generate_config("fast", ["render.device=gpu"])


@pytest.mark.blender
def test_blender_on_a_machine_without_a_gpu_renders_on_the_cpu():
    import bpy

    from datagen.blender.render import cycles_devices, use_device

    found = cycles_devices()
    device = use_device("auto")
    assert device == choose_device("auto", found)
    assert bpy.context.scene.cycles.device == ("GPU" if device.is_gpu else "CPU")
    if not found:
        with pytest.raises(ConfigError, match="found no CUDA device"):
            use_device("cuda")
