"""Typed errors of ``wiros verify``."""

from wiros.errors import InputFileError, ParameterError, WirosError


class VerifyError(WirosError):
    """Base class of verification errors."""


class ManifestError(InputFileError, VerifyError):
    """The run manifest is missing, unreadable or inconsistent (the message names the file and the entry)."""


__all__ = ["InputFileError", "ManifestError", "ParameterError", "VerifyError"]
