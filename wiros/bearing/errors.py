"""Typed errors of the bearing layer. Each carries a short ``reason`` used as a drop-counter key."""

from wiros.errors import InputFileError, ParameterError, WirosError


class BearingError(WirosError):
    """Base class of bearing-layer errors."""

    reason = "bearing_error"


class BadCsi(BearingError):
    """A frame's CSI cannot be used (NaN/inf, all zero, too few valid chains, wrong shape)."""

    reason = "bad_csi"

    def __init__(self, message: str, reason: str | None = None) -> None:
        if reason:
            self.reason = reason
        super().__init__(message)


class CalibrationError(BearingError):
    """A calibration cannot be computed or does not fit the data it is applied to."""

    reason = "calibration_error"


class CalibrationFileError(InputFileError, CalibrationError):
    """A calibration file is missing, corrupt, of an unknown version or fails its checksum/shape/key checks."""

    reason = "calibration_file"


class CalibrationMismatch(CalibrationError):
    """A calibration was applied to a frame of a different (rx_id, chan, bw) key or shape."""

    reason = "calibration_mismatch"


class UnknownAlgorithm(ParameterError, BearingError):
    reason = "unknown_algorithm"


__all__ = ["BadCsi", "BearingError", "CalibrationError", "CalibrationFileError", "CalibrationMismatch",
           "InputFileError", "ParameterError", "UnknownAlgorithm"]
