"""Model/training configs: YAML files with a ``model`` section (see ``config/models/``) and an
optional ``train`` section."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from dadt_ros.models.registry import ModelConfigError
from dadt_ros.paths import REPO_DIR, config_dir, in_checkout

CONFIG_DIR = REPO_DIR / "config" / "models"  # in a checkout; installed: share/dadt_ros/config


def _config_folder() -> Path:
    return CONFIG_DIR if in_checkout() else config_dir() / "models"


def resolve_config_path(name_or_path: str | Path) -> Path:
    """A path as given, or a bare name (``second_small``) looked up in ``config/models/``."""
    path = Path(name_or_path)
    if path.exists():
        return path
    folder = _config_folder()
    named = folder / f"{path.name.removesuffix('.yaml')}.yaml"
    if named.exists():
        return named
    known = sorted(p.stem for p in folder.glob("*.yaml"))
    raise FileNotFoundError(f"no config {name_or_path!r} (known in {folder}: {', '.join(known)})")


def load_config(name_or_path: str | Path) -> dict[str, Any]:
    """Parse a config file; raises :class:`ModelConfigError` when it has no ``model`` mapping."""
    path = resolve_config_path(name_or_path)
    try:
        config = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ModelConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(config, dict) or not isinstance(config.get("model"), dict):
        raise ModelConfigError(f"{path}: needs a top-level 'model' mapping")
    if not isinstance(config.setdefault("train", {}), dict):
        raise ModelConfigError(f"{path}: 'train' must be a mapping")
    return config
