"""Config checks shared by the recipes: :class:`ConfigError` and one-line checks of a config value.

Each check raises :class:`ConfigError` with one clear message naming the key, before any work starts.

Examples:
    >>> from omegaconf import OmegaConf
    >>> check_int(OmegaConf.create({"train": {"num_episodes": -1}}), "train.num_episodes")
    Traceback (most recent call last):
    ...
    moprl_recipes.checks.ConfigError: train.num_episodes must be >= 0, got -1
"""

from __future__ import annotations

import math

from omegaconf import DictConfig, OmegaConf

__all__ = ["ConfigError", "check_bool", "check_choice", "check_int", "check_num", "check_optional", "require"]


class ConfigError(ValueError):
    """A config value is wrong; raised before any work starts."""


def require(cond: bool, msg: str) -> None:
    """Raises :class:`ConfigError` with ``msg`` unless ``cond``."""
    if not cond:
        raise ConfigError(msg)


def check_int(cfg: DictConfig, path: str, minimum: int = 0) -> None:
    """``path`` holds an int (not a bool) ``>= minimum``."""
    v = OmegaConf.select(cfg, path)
    require(isinstance(v, int) and not isinstance(v, bool), f"{path} must be an int, got {v!r}")
    require(v >= minimum, f"{path} must be >= {minimum}, got {v}")


def check_bool(cfg: DictConfig, path: str, default: bool | None = None) -> None:
    """``path`` holds a bool (``default`` when unset)."""
    v = OmegaConf.select(cfg, path, default=default)
    require(isinstance(v, bool), f"{path} must be a bool, got {v!r}")


def check_num(cfg: DictConfig, path: str, minimum: float | None = 0.0, strict: bool = False) -> None:
    """``path`` holds a number ``>= minimum`` (``> minimum`` if ``strict``; ``None``: any number)."""
    v = OmegaConf.select(cfg, path)
    require(isinstance(v, (int, float)) and not isinstance(v, bool), f"{path} must be a number, got {v!r}")
    if minimum is not None:
        ok = v > minimum if strict else v >= minimum
        require(ok and not math.isnan(v), f"{path} must be {'>' if strict else '>='} {minimum}, got {v}")


def check_optional(check, cfg: DictConfig, path: str, *args, **kwargs) -> None:
    """``path`` is null (or unset), or passes ``check(cfg, path, *args, **kwargs)``."""
    if OmegaConf.select(cfg, path, default=None) is None:
        return
    try:
        check(cfg, path, *args, **kwargs)
    except ConfigError as err:
        raise ConfigError(f"{err} (or null)") from None


def check_choice(cfg: DictConfig, path: str, choices) -> None:
    """``path`` holds one of ``choices``."""
    v = OmegaConf.select(cfg, path)
    require(v in choices, f"{path} must be one of {sorted(map(str, choices))}, got {v!r}")
