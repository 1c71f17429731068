"""Errors of ``wiros view``: a port that cannot be served, a source that cannot be opened."""

from __future__ import annotations

from wiros.errors import WirosError


class ViewError(WirosError):
    """The view cannot start or go on (port in use, unusable address, no ROS runtime)."""


__all__ = ["ViewError"]
