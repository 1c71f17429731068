"""Loading :class:`SlamConfig` (and the node's own parameters) from ``wiros/config/slam_node.yaml``-style YAML."""

from __future__ import annotations

import math
from pathlib import Path

from wiros.resources import config_path
from typing import Any

from wiros.errors import InputFileError, ParameterError
from wiros.factors import ArrayMount
from wiros.io import read_yaml
from wiros.mapping import check_keys, field_names

from .backend import SlamConfig

DEFAULT_CONFIG = config_path("slam_node.yaml")


def slam_config_from_dict(d: dict[str, Any]) -> SlamConfig:
    """``slam`` section -> SlamConfig; ``*_deg`` keys fill the matching ``*_rad`` field; unknown keys are errors."""
    fields = field_names(SlamConfig)
    degrees = {name[:-4] + "_deg" for name in fields if name.endswith("_rad")}
    d = d or {}
    check_keys(d, fields | degrees, lambda unknown, _: ParameterError(f"unknown slam parameter {unknown[0]!r}"))
    kw: dict[str, Any] = {}
    for key, value in d.items():
        name = key
        if key.endswith("_deg") and key[:-4] + "_rad" in fields:
            name, value = key[:-4] + "_rad", math.radians(float(value))
        if name == "robot_mount":
            value = value if isinstance(value, ArrayMount) else ArrayMount.from_dict(value)
        kw[name] = value
    return SlamConfig(**kw)


def load_config(path: str | Path | None = None) -> tuple[SlamConfig, dict[str, Any]]:
    """(SlamConfig, node section) from a YAML file (default: the packaged slam_node.yaml)."""
    path = Path(path) if path else DEFAULT_CONFIG
    doc = read_yaml(path) or {}
    if not isinstance(doc, dict):
        raise InputFileError(path, "expected a mapping with sections slam and node")
    try:
        return slam_config_from_dict(doc.get("slam") or {}), dict(doc.get("node") or {})
    except (ParameterError, TypeError) as exc:
        raise InputFileError(path, str(exc)) from None
