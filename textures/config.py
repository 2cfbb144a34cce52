"""Load ``configs/textures.yaml`` with OmegaConf and apply ``key=value`` dotlist overrides."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from omegaconf import DictConfig, OmegaConf
from geometry.errors import ConfigError

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "textures.yaml"


def load_config(overrides: Sequence[str] | None = None, path: str | Path | None = None) -> DictConfig:
    """The texture-augmentation config: ``path`` (default configs/textures.yaml) merged with ``overrides``.

    ``overrides`` are OmegaConf dotlist strings such as ``"texture.resolution=256"``. A key that is not in the
    file is an error (a typo would otherwise be silently ignored).
    """
    path = Path(path) if path is not None else DEFAULT_CONFIG
    if not path.exists():
        raise FileNotFoundError(f"texture config not found: {path}")
    cfg = OmegaConf.load(path)
    if overrides:
        for item in overrides:
            if "=" not in item:
                raise ConfigError(f"override {item!r} is not of the form key=value")
        OmegaConf.set_struct(cfg, True)
        try:
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))
        except Exception as exc:  # omegaconf raises ConfigKeyError and friends
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__  # omegaconf adds full_key lines
            raise ConfigError(f"bad override in {list(overrides)} for {path}: {first}",
                              hint=f"the keys and their values: {path}") from exc
        OmegaConf.set_struct(cfg, False)
    return cfg


def to_dict(cfg: DictConfig | dict | None) -> dict[str, Any]:
    """A plain, picklable dict (resolved) from a DictConfig or dict."""
    if cfg is None:
        return {}
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return dict(cfg)
