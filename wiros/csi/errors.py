"""Typed errors of the CSI layer. Each decode error carries a short ``reason`` used as the drop counter key; the
router-control errors (:class:`RouterError` and its kinds) are raised by :mod:`wiros.csi.router` and retried, when
transient, by :mod:`wiros.csi.router_worker`."""

from wiros.errors import InputFileError, ParameterError, WirosError


class CsiError(WirosError):
    """Base class of CSI-layer errors."""


class DecodeError(CsiError):
    """A datagram could not be decoded. ``reason`` is a stable short key (``truncated``, ``bad_magic``, ...)."""

    reason = "decode_error"

    def __init__(self, message: str) -> None:
        super().__init__(f"{self.reason}: {message}")


class TruncatedDatagram(DecodeError):
    reason = "truncated"


class OversizedDatagram(DecodeError):
    reason = "oversized"


class BadMagic(DecodeError):
    reason = "bad_magic"


class UnknownChip(DecodeError):
    reason = "unknown_chip"


class BadChanspec(DecodeError):
    reason = "bad_chanspec"


class BadCoreStream(DecodeError):
    reason = "bad_core_stream"


class LengthMismatch(DecodeError):
    """The CSI length does not match the bandwidth in the chanspec."""

    reason = "length_mismatch"


class CaptureError(InputFileError, CsiError):
    """A capture or recording file is corrupt, truncated or of an unsupported kind."""


class RouterError(CsiError):
    """Router control failed (unreachable, authentication, command failure)."""


class RouterUnreachable(RouterError):
    """No TCP/SSH connection could be made (refused, no route, connect timeout)."""


class RouterAuthError(RouterError):
    """The router rejected the credentials."""


class HostKeyError(RouterError):
    """The router's host key could not be verified."""


class UnknownHostKey(HostKeyError):
    """The host is not in known_hosts and trusting new keys is off."""


class HostKeyMismatch(HostKeyError):
    """The host key differs from the one in known_hosts: possible man-in-the-middle; never accepted."""


class RouterConnectionLost(RouterError):
    """The SSH connection dropped while a command was running (or before it could start)."""


class RouterTimeout(RouterError):
    """A command did not finish within its timeout."""


class RouterCommandError(RouterError):
    """A router command exited non-zero; ``exit_status`` and ``stderr`` say why."""

    def __init__(self, operation: str, exit_status: int, stderr: str) -> None:
        self.operation, self.exit_status, self.stderr = operation, exit_status, stderr
        detail = stderr.strip()[-500:] or "(no stderr)"
        super().__init__(f"router {operation} failed with exit status {exit_status}: {detail}")


# what :func:`wiros.csi.router_worker.with_retries` retries
TRANSIENT_ERRORS: tuple[type[RouterError], ...] = (RouterUnreachable, RouterConnectionLost, RouterTimeout)


__all__ = [
    "BadChanspec", "BadCoreStream", "BadMagic", "CaptureError", "CsiError", "DecodeError", "HostKeyError",
    "HostKeyMismatch", "LengthMismatch", "OversizedDatagram", "ParameterError", "RouterAuthError",
    "RouterCommandError", "RouterConnectionLost", "RouterError", "RouterTimeout", "RouterUnreachable",
    "TRANSIENT_ERRORS", "TruncatedDatagram", "UnknownChip", "UnknownHostKey",
]
