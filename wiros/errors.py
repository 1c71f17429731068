"""Root of the wiros exception hierarchy.

Every error that wiros raises on bad input derives from :class:`WirosError`, so callers can catch one type.
Subpackages define their own typed errors in their ``errors`` module (for example :mod:`wiros.csi.errors`).
"""


class WirosError(Exception):
    """Base class of every wiros error."""


class InputFileError(WirosError):
    """A file given to wiros is missing, corrupt, truncated or of the wrong kind.

    The message always names the file and the problem.
    """

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ParameterError(WirosError, ValueError):
    """A parameter (CLI flag, ROS parameter, service request field) is invalid."""
