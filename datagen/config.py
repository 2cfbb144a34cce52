"""Generation config: ``configs/generate/paper.yaml`` is the base, a preset overlays it, ``key=value`` overrides last."""
from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
PRESETS = ("paper", "fast")


def load_generate_config(preset: str = "paper", overrides: list[str] | None = None) -> DictConfig:
    """Compose the generation config. Unknown override keys are an error (typos must not pass silently)."""
    base_dir = CONFIG_DIR / "generate"
    if preset not in PRESETS and not (base_dir / f"{preset}.yaml").exists():
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    cfg = OmegaConf.load(base_dir / "paper.yaml")
    if preset != "paper":
        cfg = OmegaConf.merge(cfg, OmegaConf.load(base_dir / f"{preset}.yaml"))
    OmegaConf.set_struct(cfg, True)
    if overrides:
        try:
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))
        except Exception as exc:
            raise ValueError(f"bad override in {overrides}: {exc}") from exc
    OmegaConf.set_struct(cfg, False)
    return cfg


def config_to_dict(cfg: DictConfig) -> dict:
    return OmegaConf.to_container(cfg, resolve=True)
