"""Train a stage of the refiner / ranker (Hydra config: configs/train.yaml).

    python pipelines/train.py stage=refine data.root=DIR val_root=VAL_DIR model=small out=runs/refine
    python pipelines/train.py stage=rank   data.root=DIR val_root=VAL_DIR model=small out=runs/rank
    python pipelines/train.py stage=e2e    data.root=DIR val_root=VAL_DIR model=small out=runs/e2e \\
        init.refiner=runs/refine/checkpoints/last.pt init.ranker=runs/rank/checkpoints/last.pt
    torchrun --nproc_per_node=8 pipelines/train.py stage=refine data.root=DIR ...      # DDP, one process per GPU
    python pipelines/train.py ... resume=true                                          # continue the run in out=
    python pipelines/train.py ... debug=default                                        # CPU, no workers, 4 steps

Any config entry can be overridden (trainer.max_steps=500 trainer=cpu data.batch_size=16 ...);
`--cfg job` prints the composed config. Export a result with pipelines/export.py --checkpoint OUT/checkpoints/last.pt.
Without data.root it trains on out/dataset (where `python pipelines/generate.py --scenes 1000` writes) when that
folder exists in the current directory.

A user error (a bad value such as trainer.max_steps=abc, a missing or damaged dataset or checkpoint) prints one
line `error: ...` (and `hint: ...`) and exits with status 2; `--debug` (or FPSYNTH_DEBUG=1) shows its traceback.
A bad choice (stage=bogus), an unknown key (trainer.bogus=1) or an override Hydra cannot parse is found by
composing the config before the run starts, and is a user error too. Internal errors keep their traceback.
"""
from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from geometry.errors import ConfigError
from pipelines import cli
from training.train import train
from training.trainer.distributed import Launch


CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
"""Absolute, so that the ``fpsynth-train`` console script (which imports this module) finds the configs as
``python pipelines/train.py`` does."""


@hydra.main(version_base="1.3", config_path=CONFIGS, config_name="train")
def main(cfg: DictConfig) -> None:
    try:
        result = train(cfg)
    except Exception as exc:  # Hydra prints any exception with its traceback; user errors get one line, exit 2
        lines = cli.user_error_lines(exc)
        if lines is None or cli.debug_enabled([]):
            raise
        print("\n".join(lines), file=sys.stderr)
        raise SystemExit(cli.EXIT_USER_ERROR) from None
    if Launch.from_environ(os.environ).rank == 0:
        logging.getLogger("train").info("done: %s", json.dumps({k: v for k, v in result.items() if k != "val"}))
        from training.validate import summary_lines

        for line in summary_lines(result["val"]):
            print(line)
        print(f"checkpoint: {result['checkpoint']}")


def check_overrides(argv: list[str]) -> None:
    """Compose the config from ``argv`` as Hydra will, so that a bad choice, an unknown key or an override Hydra
    cannot parse raises :class:`ConfigError` (exit 2, one line and a hint) instead of Hydra's report (exit 1).
    Multirun sweeps and other config folders or names are left to Hydra."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.utils import get_args_parser
    from hydra.errors import ConfigCompositionException, MissingConfigException, OverrideParseException

    args, _ = get_args_parser().parse_known_args(argv)
    if args.multirun or args.config_path or args.config_dir or args.config_name or args.experimental_rerun:
        return
    try:
        with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
            compose("train", overrides=list(args.overrides), return_hydra_config=True)
    except MissingConfigException as exc:
        group, _, value = (exc.missing_cfg_file or "").partition("/")
        if not exc.options or not value:
            raise ConfigError(str(exc).splitlines()[0]) from None
        raise ConfigError(f"{group}={value}: configs/{group}/ has no option {value!r}",
                          hint=f"choose one of {', '.join(f'{group}={o}' for o in exc.options)}") from None
    except ConfigCompositionException as exc:
        first = str(exc).splitlines()[0]
        key = first.split("'")[1] if first.startswith("Could not override '") else None
        if key is not None and "not in struct" in str(exc.__cause__):
            raise ConfigError(f"unknown key {key} (in the override {_override(args.overrides, key)})",
                              hint=f"python pipelines/train.py --cfg job prints every key with its value; "
                                   f"+{key}=VALUE adds a key the config does not have") from None
        raise ConfigError(f"{first} {str(exc.__cause__ or '').splitlines()[0] if exc.__cause__ else ''}".strip(),
                          hint="python pipelines/train.py --cfg job prints every key with its value") from None
    except OverrideParseException as exc:
        raise ConfigError(f"cannot read the override: {str(exc).splitlines()[0]}",
                          hint="overrides are key=value (Hydra's grammar: "
                               "https://hydra.cc/docs/advanced/override_grammar/basic/)") from None


def _override(overrides: list[str], key: str) -> str:
    return next((o for o in overrides if o.split("=", 1)[0].lstrip("+~") == key), key)


def entry_point() -> None:
    """The ``fpsynth-train`` console script (and ``python pipelines/train.py``)."""
    if "--debug" in sys.argv:  # ours, not Hydra's: strip it before Hydra parses the command line
        sys.argv.remove("--debug")
        os.environ[cli.DEBUG_ENV] = "1"
    try:
        check_overrides(sys.argv[1:])
    except ConfigError as exc:
        if cli.debug_enabled([]):
            raise
        print("\n".join(cli.user_error_lines(exc)), file=sys.stderr)
        raise SystemExit(cli.EXIT_USER_ERROR) from None
    main()


if __name__ == "__main__":
    entry_point()
