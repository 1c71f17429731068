"""Typed errors of the process supervisor."""

from __future__ import annotations

from wiros.errors import InputFileError, WirosError


class LaunchError(WirosError):
    """Base class of supervisor errors."""


class LaunchConfigError(LaunchError, InputFileError):
    """A launch YAML file is unreadable or invalid; the message names the file and the offending key."""


class ReadinessTimeout(LaunchError):
    """A process did not become ready (port, file or log line) within its timeout."""


class ProcessFailed(LaunchError):
    """A required process exited while the graph was starting or running."""


__all__ = ["LaunchConfigError", "LaunchError", "ProcessFailed", "ReadinessTimeout"]
