"""A dataset made before a generation setting existed resumes under a version that has it, at its default."""
from __future__ import annotations

import pytest

from datagen.config import config_to_dict, load_generate_config
from datagen.runs.manifest import with_new_defaults


def test_settings_added_later_are_filled_with_their_defaults_and_a_changed_one_still_differs():
    now = config_to_dict(load_generate_config("fast"))
    old = {k: v for k, v in now.items() if k not in ("targets", "depth_sensor")}  # sections newer than the dataset
    old["cameras"] = {k: v for k, v in now["cameras"].items() if k != "K"}
    assert with_new_defaults(old, now, "fast") == now
    changed = config_to_dict(load_generate_config("fast", ["depth_sensor.enabled=true"]))
    assert with_new_defaults(old, changed, "fast") != changed
    other = config_to_dict(load_generate_config("fast", ["render.samples=2"]))
    assert with_new_defaults(old, other, "fast")["render"] != other["render"]  # recorded settings are compared as they are


@pytest.mark.parametrize("preset", ["no-such-preset"])
def test_an_unknown_recorded_preset_compares_as_recorded(preset):
    now = config_to_dict(load_generate_config("fast"))
    old = {k: v for k, v in now.items() if k != "targets"}
    assert with_new_defaults(old, now, preset) == old
