"""Typed errors of :mod:`wiros.factors`."""

from wiros.errors import ParameterError, WirosError


class FactorError(WirosError):
    """A factor could not be built from the given measurement (for example a non-finite angle or sigma)."""


class BadSigmaError(FactorError, ParameterError):
    """A bearing sigma is not a positive finite number of radians."""


__all__ = ["FactorError", "BadSigmaError"]
