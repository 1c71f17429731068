"""Typed errors of the CSI layer. Each decode error carries a short ``reason`` used as the drop counter key."""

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


__all__ = [
    "BadChanspec", "BadCoreStream", "BadMagic", "CaptureError", "CsiError", "DecodeError", "LengthMismatch",
    "OversizedDatagram", "ParameterError", "RouterError", "TruncatedDatagram", "UnknownChip",
]
