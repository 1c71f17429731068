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


class YamlError(InputFileError):
    """A file that is not valid YAML. ``line`` and ``column`` (1-based, None when the parser gives no position)
    locate the problem; ``detail`` is the parser's short description of it."""

    def __init__(self, path: object, problem: str, line: int | None = None, column: int | None = None,
                 detail: str = "") -> None:
        super().__init__(path, problem)
        self.line, self.column, self.detail = line, column, detail or problem

    @property
    def where(self) -> str:
        """`` at line L, column C`` when the position is known, else ``""``."""
        return f" at line {self.line}, column {self.column}" if self.line is not None else ""


def parse_yaml(text: str, source: str | Path) -> Any:
    """Parse YAML text read from ``source`` safely; a syntax error -> :class:`YamlError` naming ``source``."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise YamlError(source, f"not valid YAML: {exc}", mark.line + 1 if mark is not None else None,
                        mark.column + 1 if mark is not None else None,
                        str(getattr(exc, "problem", None) or exc)) from None


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file safely; any problem with the file -> :class:`InputFileError` (:class:`YamlError` when it
    is not valid YAML)."""
    return parse_yaml(read_text(path), path)
