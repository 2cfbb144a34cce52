"""A dataset made before a generation setting existed resumes under a version that has it, at its default."""
from __future__ import annotations

import pytest

from datagen.config import config_to_dict, load_generate_config
from datagen.runs.manifest import adopt_legacy_settings, with_new_defaults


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


def _without(config: dict, section: str, *keys: str) -> dict:
    out = dict(config)
    out[section] = {k: v for k, v in config[section].items() if k not in keys}
    return out


def test_a_paper_dataset_begun_before_the_new_physics_settings_is_finished_as_it_was_begun():
    """freeze_at_rest and hull_subdivisions changed how paper scenes settle: a dataset recorded without them gets
    their former values for its remaining scenes (with a warning), so a plain re-run resumes it unchanged."""
    cfg = load_generate_config("paper")
    assert cfg.physics.freeze_at_rest and cfg.physics.hull_subdivisions > 0  # the new defaults
    old = _without(config_to_dict(cfg), "physics", "freeze_at_rest", "hull_subdivisions")
    with pytest.warns(UserWarning, match="physics.freeze_at_rest, physics.hull_subdivisions existed"):
        adopted = adopt_legacy_settings(cfg, old, "paper")
    assert adopted == {"physics.freeze_at_rest": False, "physics.hull_subdivisions": 0}
    assert cfg.physics.freeze_at_rest is False and cfg.physics.hull_subdivisions == 0
    assert with_new_defaults(old, config_to_dict(cfg), "paper") == config_to_dict(cfg)  # the same config: resumes


def test_another_value_of_a_new_physics_setting_on_an_old_dataset_is_refused_and_a_new_dataset_keeps_its_own():
    asked = load_generate_config("paper", ["physics.hull_subdivisions=2"])
    old = _without(config_to_dict(asked), "physics", "freeze_at_rest", "hull_subdivisions")
    with pytest.warns(UserWarning, match="freeze_at_rest"):
        assert adopt_legacy_settings(asked, old, "paper") == {"physics.freeze_at_rest": False}
    assert asked.physics.hull_subdivisions == 2
    assert with_new_defaults(old, config_to_dict(asked), "paper") != config_to_dict(asked)  # refused as different
    new = load_generate_config("paper")
    assert adopt_legacy_settings(new, config_to_dict(new), "paper") == {}
    assert new.physics.freeze_at_rest is True
