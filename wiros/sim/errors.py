"""Typed errors of the simulator and of the virtual router."""

from wiros.errors import InputFileError, ParameterError, WirosError


class SimError(WirosError):
    """Base class of simulator errors."""


class SceneError(InputFileError, SimError):
    """A scene file (or scene mapping) is missing, not YAML, or describes an invalid scene. Names file and problem."""


class UnknownNode(SimError, KeyError):
    """A receiver, transmitter or robot id that the scene does not define."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else "unknown node"


class VirtualRouterError(WirosError):
    """Base class of virtual-router errors."""


class CommandError(VirtualRouterError):
    """A router tool rejected its arguments; ``message`` is what the tool prints on stderr, ``rc`` its exit code."""

    def __init__(self, message: str, rc: int = 1) -> None:
        super().__init__(message)
        self.message = message
        self.rc = rc


class RouterOffline(VirtualRouterError):
    """The router is rebooting (or stopped): no SSH, no UDP."""


class NotLoopbackError(VirtualRouterError, ParameterError):
    """A bind or destination address outside 127.0.0.0/8: the virtual router never leaves loopback."""


class SshdUnavailable(WirosError):
    """sshd cannot run here (not installed, not root, or it failed to start)."""


__all__ = ["CommandError", "InputFileError", "NotLoopbackError", "ParameterError", "RouterOffline", "SceneError",
           "SimError", "SshdUnavailable", "UnknownNode", "VirtualRouterError", "WirosError"]
