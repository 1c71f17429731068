"""Reading the project's small text files (YAML configs, scenes, arrays, APS lists) with one error contract:
anything wrong with the file raises :class:`~wiros.errors.InputFileError` naming the file and the problem."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from wiros.errors import InputFileError


def read_text(path: str | Path) -> str:
    """The UTF-8 text of ``path``; missing, a directory, unreadable or binary -> :class:`InputFileError`."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(path, "file not found") from None
    except IsADirectoryError:
        raise InputFileError(path, "is a directory, expected a file") from None
    except UnicodeDecodeError as exc:
        raise InputFileError(path, f"not a text file (invalid UTF-8 at byte {exc.start})") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file safely; any problem with the file -> :class:`InputFileError`."""
    import yaml

    text = read_text(path)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputFileError(path, f"not valid YAML: {exc}") from None
