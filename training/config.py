"""Checks of a composed training config (``configs/train.yaml``) before anything runs, and the dataset default.

:func:`check_train_config` (the first thing ``training.train.train`` does) checks the type and range of every
key the trainer reads as a number, a switch or a choice, and raises one ``ConfigError`` whose one line names
each bad key, its value and what is expected, e.g.::

    trainer.max_steps='abc': expected an integer >= 1 or null (null: stage.epochs x trainer.steps_per_epoch)

Hydra parses ``key=10`` as an int and ``key=abc`` as a string; a string that reads as the right kind of number
(``'100'``) is accepted, as is a float with an integral value (``1e3``); booleans are never numbers.

``data.root`` (``???`` in ``configs/data/default.yaml``, so a data config used on its own still needs one): when
it is not given, :func:`resolve_data_root` uses ``out/dataset``, where ``python pipelines/generate.py`` writes
without ``--dataset``, relative to the current directory, if that folder exists, and otherwise says how to
make a dataset. The default lives in code rather than in the config so that a data group option can still
set its own root. The path is made absolute (so checkpoints and ``config.yaml`` record where the data was).
A URL (``s3://bucket/ds``, ``https://...``, ``pipe:...``) for ``data.root`` or ``val_root`` is replaced by its
node-local mirror (``dataset.remote``: the small files copied, the shards streamed from the URL, or cached on
the node with ``data.shards.cache``).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from dataset.layout import DEFAULT_DATASET
from dataset.remote import mirror_dataset
from dataset.storage import is_url
from geometry.errors import ConfigError
from posenet.profiles import PROFILES
from posenet.render import BACKENDS

DEFAULT_DATA_ROOT = DEFAULT_DATASET
"""``data.root``'s default (``configs/data/default.yaml``): ``pipelines/generate.py``'s default output folder."""
GENERATE_HINT = ("generate one with: python pipelines/generate.py --scenes 1000 (writes out/dataset here; "
                 "--preset fast for a quick one), or pass data.root=DIR")

_ABSENT = object()


def _int(low: int, nullable: bool = False, note: str = "") -> tuple[str, Callable[[Any], bool]]:
    what = f"an integer >= {low}" + (" or null" if nullable else "") + (f" ({note})" if note else "")

    def ok(v: Any) -> bool:
        if v is None:
            return nullable
        n = _as_number(v, integer=True)
        return n is not None and n >= low

    return what, ok


def _float(low: float, high: float | None = None, strict: bool = False, nullable: bool = False,
           note: str = "") -> tuple[str, Callable[[Any], bool]]:
    rng = f"> {low:g}" if strict else (f">= {low:g}" if high is None else f"in [{low:g}, {high:g}]")
    what = f"a number {rng}" + (" or null" if nullable else "") + (f" ({note})" if note else "")

    def ok(v: Any) -> bool:
        if v is None:
            return nullable
        x = _as_number(v, integer=False)
        return x is not None and (x > low if strict else x >= low) and (high is None or x <= high)

    return what, ok


def _choice(*options: str, pattern: Callable[[str], bool] | None = None) -> tuple[str, Callable[[Any], bool]]:
    what = "one of " + ", ".join(options)
    return what, lambda v: v is not None and not isinstance(v, bool) and (
        str(v) in options or (pattern is not None and pattern(str(v))))


def _bool() -> tuple[str, Callable[[Any], bool]]:
    return "true or false", lambda v: isinstance(v, bool)


def _threads(v: Any) -> bool:
    if str(v) == "auto" and not isinstance(v, bool):
        return True
    n = _as_number(v, integer=True)
    return n is not None and n >= 1


def _cuda_index(s: str) -> bool:
    return s.startswith("cuda:") and s[5:].isdigit()


RULES: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "seed": _int(0),
    "resume": _bool(),
    "stage.name": _choice("refine", "rank", "e2e"),
    "stage.epochs": _int(1, note="used when trainer.max_steps is null"),
    "stage.iterations": _int(1, note="refinement steps each refiner example is trained through"),
    "stage.loss.refiner": _choice("l2", "points"),
    "trainer.device": ("auto, cpu, cuda or cuda:N", _choice("auto", "cpu", "cuda", pattern=_cuda_index)[1]),
    "trainer.precision": _choice("auto", "32", "bf16", "16"),
    "trainer.threads": ("auto or an integer >= 1", _threads),
    "trainer.max_steps": _int(1, nullable=True, note="null: stage.epochs x trainer.steps_per_epoch"),
    "trainer.steps_per_epoch": _int(1, nullable=True, note="null: estimated from the dataset"),
    "trainer.stop_at_step": _int(1, nullable=True),
    "trainer.max_minutes": _float(0.0, strict=True, nullable=True),
    "trainer.optimizer.name": _choice("adamw", "adam", "sgd"),
    "trainer.optimizer.lr": _float(0.0, strict=True),
    "trainer.optimizer.weight_decay": _float(0.0),
    "trainer.schedule.warmup_steps": _int(0),
    "trainer.schedule.warmup_start": _float(0.0, 1.0),
    "trainer.schedule.min_lr_ratio": _float(0.0, 1.0),
    "trainer.grad_clip": _float(0.0, nullable=True, note="null or 0: no clipping"),
    "trainer.checkpoint_every": _int(1),
    "trainer.keep_checkpoints": _int(0),
    "trainer.val_every": _int(0, nullable=True, note="0: only at the end"),
    "trainer.log_every": _int(1),
    "trainer.progress": _bool(),
    "trainer.tensorboard": _bool(),
    "trainer.image_panels": _int(0),
    "data.batch_size": _int(1),
    "data.seed": _int(0),
    "data.crop_size": _int(8),
    "data.errors": _choice("raise", "warn", "skip"),
    "data.shards.resample": _bool(),
    "data.shards.epochs": _int(1, nullable=True),
    "data.shards.cache": _bool(),
    "data.shuffle.views": _int(0),
    "data.shuffle.examples": _int(0),
    "data.loader.num_workers": _int(0),
    "data.loader.prefetch_factor": _int(1),
    "data.render.where": _choice("auto", "worker", "main"),
    "data.render.backend": _choice(*sorted(BACKENDS)),
    "data.profile": _choice(*sorted(PROFILES)),
    "data.rank.num_hypotheses": _int(2),
    "val.batch_size": _int(1),
    "val.max_batches": _int(1),
}
"""Config key -> (what is expected, check). Keys absent from a config are skipped."""


def check_train_config(cfg: DictConfig) -> None:
    """Raise ConfigError naming every key of :data:`RULES` whose value has a wrong type or range."""
    problems = []
    for key, (what, ok) in RULES.items():
        try:
            value = OmegaConf.select(cfg, key, default=_ABSENT, throw_on_missing=True)
        except OmegaConfBaseException as exc:
            problems.append(f"{key}: {_first_line(exc)}")
            continue
        if value is _ABSENT:
            continue
        if not ok(value):
            problems.append(f"{key}={_show(value)}: expected {what}")
    if problems:
        group = problems[0].split(".", 1)[0].split("=", 1)[0].split(":", 1)[0]
        where = {"trainer": "configs/trainer/default.yaml", "data": "configs/data/default.yaml",
                 "stage": "configs/stage/*.yaml"}.get(group, "configs/train.yaml")
        raise ConfigError("; ".join(problems), hint=f"the keys and what they mean: {where}")


def resolve_data_root(cfg: DictConfig) -> Path:
    """``cfg.data.root`` (unset: ``out/dataset`` when it exists) as an absolute path, written back into ``cfg``.

    Raises ConfigError (with the generate.py command as its hint) when it is unset and the default folder does
    not exist; a given folder that is missing or not a dataset is reported by ``dataset.integrity``.
    """
    try:
        missing = OmegaConf.is_missing(cfg.data, "root")
        root = None if missing else OmegaConf.select(cfg, "data.root", default=None)
    except OmegaConfBaseException as exc:
        raise ConfigError(f"data.root: {_first_line(exc)}") from None
    if root is None or not str(root).strip():
        if not DEFAULT_DATA_ROOT.is_dir():
            raise ConfigError(f"no dataset: data.root is not set and the default {DEFAULT_DATA_ROOT} (pipelines/"
                              f"generate.py's output folder) does not exist in {Path.cwd()}", hint=GENERATE_HINT)
        root = DEFAULT_DATA_ROOT
    cache = bool(OmegaConf.select(cfg, "data.shards.cache", default=False))
    if cfg.get("val_root") and is_url(str(cfg.val_root)):
        cfg.val_root = str(mirror_dataset(str(cfg.val_root), cache_shards=cache, key="val_root"))
    if is_url(str(root)):  # a dataset URL: its node-local mirror stands for it (dataset.remote)
        path = mirror_dataset(str(root), cache_shards=cache)
    else:
        path = Path(str(root)).expanduser().resolve()
    cfg.data.root = str(path)
    return path


def _as_number(v: Any, integer: bool) -> float | int | None:
    """``v`` as a finite int (``integer``) or float; None when it is not one."""
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, str):
        try:
            v = int(v.strip()) if integer else float(v.strip())
        except ValueError:
            try:
                v = float(v.strip())
            except ValueError:
                return None
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    if integer:
        return int(v) if float(v).is_integer() else None
    return float(v)


def _show(v: Any) -> str:
    return "null" if v is None else repr(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else str(v)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
