"""Typed errors of the simulator."""

from wiros.errors import InputFileError, ParameterError, WirosError


class SimError(WirosError):
    """Base class of simulator errors."""


class SceneError(InputFileError, SimError):
    """A scene file (or scene mapping) is missing, not YAML, or describes an invalid scene. Names file and problem."""


class UnknownNode(SimError, KeyError):
    """A receiver, transmitter or robot id that the scene does not define."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else "unknown node"


__all__ = ["InputFileError", "ParameterError", "SceneError", "SimError", "UnknownNode", "WirosError"]
