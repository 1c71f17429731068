"""Files shipped inside the wiros package (``wiros/config/*.yaml``), found through :mod:`importlib.resources` so
they resolve the same from a wheel, an editable install or a source tree."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from wiros.errors import InputFileError


def config_path(name: str) -> Path:
    """Path of the packaged config file ``wiros/config/<name>`` (not checked; see :func:`packaged_config`)."""
    return Path(str(resources.files("wiros") / "config" / name))


def packaged_config(name: str) -> Path:
    """Path of the packaged config file ``wiros/config/<name>``; :class:`InputFileError` when the install lacks it
    (a broken package must not fall back to built-in defaults silently)."""
    path = config_path(name)
    if not path.is_file():
        raise InputFileError(path, "packaged config file missing: the wiros install is incomplete")
    return path
