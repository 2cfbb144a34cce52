"""Network construction for training: the networks of ``cfg.model``, started from ``init.*`` when given.

``init.NAME`` is a training checkpoint (``.pt``) or an exported folder (for instance FoundationPose's released
weights, imported by ``pipelines/import_foundationpose.py``); an exported folder defines its network, which the
trainer has written into ``model.NAME`` before this runs (``training.profile_config.adopt_init_exports``), so their
architecture and arguments agree. ``init.ranker_encoder`` starts the ranker's pair encoder from a refiner. The
data config's crop size must equal the networks' input size (:func:`check_compatible`). The refiner's rotation bound is its
own argument (``model.refiner.args.max_rotation_deg``); nothing in the data config repeats it.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torch import nn

from geometry.errors import ConfigError
from posenet.export import ExportedModelError, load_exported, read_export_config
from posenet.models import architecture_role, model_from_config, model_spec, unwrap_model
from training.checkpoint_file import CheckpointError, load_checkpoint, model_from_checkpoint, read_checkpoint


def build_networks(cfg: DictConfig, names: Sequence[str],
                   report: Callable[[str], None] | None = None) -> dict[str, nn.Module]:
    """The networks ``names`` from ``cfg.model``, each initialised from ``cfg.init[name]`` when that is set.

    ``init.NAME`` is a training checkpoint (``.pt``, e.g. the previous stage's ``checkpoints/last.pt``) or an
    exported model folder; its architecture and arguments must equal ``cfg.model.NAME``'s. ``report`` (e.g. a
    logger's ``info``) gets one line per network initialised from ``init.*``: which key, file, network and step.
    """
    nets = {}
    for name in names:
        if name not in cfg.model:
            raise ConfigError(f"model config has no {name!r} section (configs/model/*.yaml needs refiner and ranker)")
        net = model_from_config(OmegaConf.to_container(cfg.model[name], resolve=True))
        init = cfg.init
        if name == "ranker" and init.get("ranker_encoder") and not init.get("ranker"):
            line = copy_pair_encoder(net, init["ranker_encoder"])
            if report is not None:
                report(line)
        if init.get(name):
            line = load_init(net, init[name], name)
            if report is not None:
                report(line)
        nets[name] = net
    check_compatible(cfg, nets)
    return nets


def load_init(net: nn.Module, src: str | Path, name: str) -> str:
    """Load weights into ``net`` from a training checkpoint file or an exported folder; clear error on mismatch.

    Returns the line that says what was loaded (``init.refiner: refiner weights from FILE (step 500)``).
    """
    src = Path(src)
    if src.is_dir():
        try:
            other = load_exported(src)
        except ExportedModelError as exc:
            raise ConfigError(f"init.{name}={src}: {exc}") from exc
        if model_spec(other) != model_spec(net):
            raise ConfigError(f"init.{name}={src}: exported {model_spec(other)} but the config builds "
                              f"{model_spec(net)}; pick the matching model=... option")
        net.load_state_dict(other.state_dict())
        step = (read_export_config(src).get("extra") or {}).get("checkpoint_step")
        return f"init.{name}: {model_spec(net)[0]} weights from exported folder {src}" + \
            (f" (step {step})" if step is not None else "")
    try:
        ckpt = load_checkpoint(src, net, restore_rng=False)
    except CheckpointError as exc:
        hint = None if isinstance(exc, FileNotFoundError) else \
            "pick the model=... option the checkpoint was trained with"
        raise ConfigError(f"init.{name}={src}: {exc}", hint=hint) from exc
    stage = (ckpt.get("extra") or {}).get("stage")
    return f"init.{name}: {ckpt['model_name']} weights from {src} (step {ckpt['step']}" + \
        (f" of stage {stage})" if stage else ")")


def copy_pair_encoder(ranker: nn.Module, src: str | Path) -> str:
    """Start the ranker's pair encoder and positional embedding from a refiner (``init.ranker_encoder``).

    Both networks share that architecture (DESIGN "ranker net": "same encoder"), so the refiner's
    features, already trained to see how a render differs from the observation, spare the rank stage
    from learning them from its weaker ranking signal. Our addition; the paper trains the ranker from scratch.
    Returns the line that says what was loaded.
    """
    src = Path(src)
    step = None
    try:
        if src.is_dir():
            refiner = load_exported(src)
        else:
            ckpt = read_checkpoint(src)
            refiner, step = model_from_checkpoint(ckpt), ckpt["step"]
    except Exception as exc:  # noqa: BLE001 - reported with the config key that named the file
        raise ConfigError(f"init.ranker_encoder={src}: {exc}") from exc
    if architecture_role(model_spec(refiner)[0]) != "refiner":
        raise ConfigError(f"init.ranker_encoder={src}: holds a {model_spec(refiner)[0]}, expected a refiner")
    theirs = {k: v for k, v in refiner.state_dict().items() if k.startswith("encoder.") or k == "pos_embed"}
    mine = unwrap_model(ranker).state_dict()
    wrong = [k for k, v in theirs.items() if k not in mine or mine[k].shape != v.shape]
    if wrong:
        raise ConfigError(f"init.ranker_encoder={src}: the refiner's encoder does not fit the ranker's "
                          f"(e.g. {wrong[0]}); both need the same in_channels, width and input_size")
    unwrap_model(ranker).load_state_dict(theirs, strict=False)
    return (f"init.ranker_encoder: ranker pair encoder and positional embedding from the refiner in {src}"
            + (f" (step {step})" if step is not None else ""))


def check_compatible(cfg: DictConfig, nets: Mapping[str, nn.Module]) -> None:
    """Raise ConfigError unless the data config's crop size matches the networks' input size."""
    size = int(cfg.data.crop_size)
    for name, net in nets.items():
        net = unwrap_model(net)
        if net.input_size != size:
            raise ConfigError(f"data.crop_size={size} but model.{name} takes {net.input_size}x{net.input_size} crops; "
                              f"set data.crop_size={net.input_size}")
