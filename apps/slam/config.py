"""Loading :class:`SlamConfig` (and the node's own parameters) from ``wiros/config/slam_node.yaml``-style YAML."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from wiros.resources import config_path
from typing import Any

import yaml

from wiros.errors import InputFileError, ParameterError
from wiros.factors import ArrayMount

from .backend import SlamConfig

DEFAULT_CONFIG = config_path("slam_node.yaml")


def slam_config_from_dict(d: dict[str, Any]) -> SlamConfig:
    """``slam`` section -> SlamConfig; ``*_deg`` keys fill the matching ``*_rad`` field; unknown keys are errors."""
    fields = {f.name for f in dataclasses.fields(SlamConfig)}
    kw: dict[str, Any] = {}
    for key, value in (d or {}).items():
        name = key
        if key.endswith("_deg") and key[:-4] + "_rad" in fields:
            name, value = key[:-4] + "_rad", math.radians(float(value))
        if name not in fields:
            raise ParameterError(f"unknown slam parameter {key!r}")
        if name == "robot_mount":
            value = value if isinstance(value, ArrayMount) else ArrayMount.from_dict(value)
        kw[name] = value
    return SlamConfig(**kw)


def load_config(path: str | Path | None = None) -> tuple[SlamConfig, dict[str, Any]]:
    """(SlamConfig, node section) from a YAML file (default: the packaged slam_node.yaml)."""
    path = Path(path) if path else DEFAULT_CONFIG
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise InputFileError(path, f"cannot open: {exc}") from None
    except yaml.YAMLError as exc:
        raise InputFileError(path, f"not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise InputFileError(path, "expected a mapping with sections slam and node")
    try:
        return slam_config_from_dict(doc.get("slam") or {}), dict(doc.get("node") or {})
    except (ParameterError, TypeError) as exc:
        raise InputFileError(path, str(exc)) from None
