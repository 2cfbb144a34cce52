"""The run's config from its preprocessing profile (``posenet.profiles``) and its ``init.*`` sources: the data config
follows ``data.profile``, and ``init.*`` folders set both the profile and the networks.

* :func:`adopt_init_exports`: an ``init.NAME`` that is an exported folder (say ``DIR/refiner`` from
  ``pipelines/import_foundationpose.py``) defines the network: its architecture and arguments replace
  ``model.NAME``, and its preprocessing profile becomes ``data.profile`` (the sources of one run must agree), so
  ``train.py stage=refine init.refiner=DIR/refiner`` fine-tunes the imported network on the inputs it was trained
  on. Each replacement is reported (one log line). A training checkpoint (``.pt``) sets the profile too, but not
  the network (its architecture must match ``model=``, ``training.networks.load_init``); so do
  ``init.ranker_encoder`` sources.
* :func:`apply_profile`: with a profile other than ``fpsynth`` (whose values ``configs/data/default.yaml`` states),
  the profile's settings replace the data config's crop ratios, xyz clip, depth filters and render backend
  (reported); with ``fpsynth`` the data config is used as it is (so its keys can still be tuned).
* :func:`input_rules`: what the data pipeline, the renders and the export take from the profile besides those
  keys: the crop-window rule, the xyz rule of a network role and the render shading.
* :func:`inherited_extra`: what an export carries on from an ``init.*`` folder: its licence and where the weights
  came from (FoundationPose's released weights are non-commercial; so is anything fine-tuned from them).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from geometry.errors import ConfigError
from posenet.crops import WindowRule, XyzRule
from posenet.export import ExportedModelError, read_export_config
from training.checkpoint_file import CheckpointError, read_checkpoint
from posenet.models import architecture_role
from posenet.profiles import DEFAULT_PROFILE, get_profile
from posenet.render.shading import Shading

Report = Callable[[str], None] | None
MODE_ROLE = {"refine": "refiner", "rank": "ranker"}
"""Data mode (``data.mode``) -> the role of the network its batches feed."""


@dataclass(frozen=True)
class InputRules:
    """The profile's rules for one network role's inputs (module docstring)."""

    window: WindowRule
    xyz: XyzRule
    shading: Shading


def input_rules(data: DictConfig, role: str) -> InputRules:
    """The crop-window rule, xyz rule (``data.target.xyz_clip`` with the profile's zeroing and near limit for
    ``role``) and render shading (the profile's, or the headlight at ``data.render.ambient``) of a data config."""
    p = get_profile(str(data.profile))
    shading = p.shading if p.shading.needs_normals else Shading("headlight", float(data.render.ambient))
    return InputRules(p.window, p.xyz_rule(role, float(data.target.xyz_clip)), shading)


def apply_profile(data: DictConfig, report: Report = None) -> None:
    """Write the profile's crop ratios, xyz clip, depth filters and render backend into ``data`` (not for fpsynth)."""
    p = get_profile(str(data.profile))
    if p.name == DEFAULT_PROFILE:
        return
    want = {"refine.crop_ratio": p.refine_crop_ratio, "rank.crop_ratio": p.rank_crop_ratio,
            "target.xyz_clip": p.xyz_clip, "render.backend": p.render_backend,
            **{f"depth.{k}": v for k, v in dataclasses.asdict(p.depth).items()}}
    changed = []
    with open_dict(data):
        for key, value in want.items():
            if OmegaConf.select(data, key, default=None) != value:
                changed.append(f"data.{key}={value}")
                OmegaConf.update(data, key, value, merge=False)
    if changed and report is not None:
        report(f"data.profile={p.name}: the profile's settings replace " + ", ".join(changed))


def adopt_init_exports(cfg: DictConfig, names: Sequence[str], report: Report = None) -> dict[str, dict[str, Any]]:
    """Take networks and profile from the exported folders among ``init.NAME`` (``names``: the stage's networks)
    and ``init.ranker_encoder``, the profile from training checkpoints; returns ``{network name: config.json-like
    dict}`` (``architecture``, ``weights.sha256``, ``licence``, ``source``) of the sources its weights come from."""
    found: dict[str, dict[str, Any]] = {}
    profiles: dict[str, str] = {}
    keys = [n for n in names if cfg.init.get(n)]
    if "ranker" in names and cfg.init.get("ranker_encoder") and not cfg.init.get("ranker"):
        keys.append("ranker_encoder")
    for key in keys:
        src = Path(str(cfg.init[key]))
        name = "ranker" if key == "ranker_encoder" else key
        if src.is_file():  # a training checkpoint: its profile and licence; its network must match model.NAME
            try:
                ckpt = read_checkpoint(src)
            except CheckpointError as exc:
                raise ConfigError(f"init.{key}={src}: {exc}") from exc
            extra = ckpt["extra"] if isinstance(ckpt["extra"], Mapping) else {}
            found[name] = {"architecture": ckpt["model_name"], "weights": {"sha256": ckpt.get("model_sha256")},
                           "licence": extra.get("licence"), "source": extra.get("source")}
            profiles[f"init.{key}"] = str(extra.get("profile", DEFAULT_PROFILE))
            continue
        if not src.is_dir():
            continue  # missing: training.networks.load_init names it
        try:
            exp = read_export_config(src)
        except ExportedModelError as exc:
            raise ConfigError(f"init.{key}={src}: {exc}") from exc
        role = architecture_role(exp["architecture"])
        if key != "ranker_encoder":
            if role != key:
                raise ConfigError(f"init.{key}={src}: holds a {exp['architecture']} (a {role}), not a {key}; "
                                  "refiner and ranker folders swapped?")
            _adopt_model(cfg, key, exp, src, report)
        found[name] = exp
        profiles[f"init.{key}"] = str((exp.get("input") or {}).get("profile", DEFAULT_PROFILE))
    if len(set(profiles.values())) > 1:
        raise ConfigError("the init.* folders were made with different preprocessing profiles ("
                          + ", ".join(f"{k}: {v}" for k, v in profiles.items()) + "); start from folders of one setup")
    if profiles:
        profile = next(iter(profiles.values()))
        if str(cfg.data.profile) != profile:
            if report is not None:
                report(f"data.profile={profile} from {', '.join(profiles)} (was {cfg.data.profile})")
            with open_dict(cfg):
                cfg.data.profile = profile
    return found


def inherited_extra(source: Mapping[str, Any] | None) -> dict[str, Any]:
    """The export extras carried on from an ``init.*`` folder's config.json: ``licence`` and ``source`` (with the
    folder's own source as ``derived_from``); {} for weights of no folder or one without a licence."""
    if not source or not source.get("licence"):
        return {}
    origin = {k: v for k, v in (source.get("source") or {}).items() if k != "config"}  # (the imported folder keeps it)
    return {"licence": source["licence"],
            "source": {"fine_tuned_from": {"architecture": source.get("architecture"),
                                           "weights_sha256": (source.get("weights") or {}).get("sha256"),
                                           "derived_from": origin or None}}}


def _adopt_model(cfg: DictConfig, name: str, exp: Mapping[str, Any], src: Path, report: Report) -> None:
    spec = {"name": exp["architecture"], "args": dict(exp["arguments"])}
    have = OmegaConf.to_container(cfg.model[name], resolve=True) if name in cfg.model else None
    if have is not None and have.get("name") == spec["name"] and dict(have.get("args") or {}) == spec["args"]:
        return
    with open_dict(cfg):
        cfg.model[name] = spec
    if report is not None:
        args = ", ".join(f"{k}={v}" for k, v in spec["args"].items())
        report(f"model.{name}: {spec['name']}({args}) from init.{name}={src}")
