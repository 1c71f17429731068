"""The command syntax of the virtual router's shell: a command string -> and-or lists of simple commands.

Nothing is ever passed to a real shell. A command string is split into words and operators by a small scanner
that only tracks quoting (operators inside quotes are literal), and each run of words is split with
:func:`shlex.split`. Supported syntax: ``&&``, ``||``, ``;``, newlines, a trailing ``&`` (background), and the
redirections ``<F``, ``>F``, ``>>F``, ``N>F``, ``N>&M`` (which targets may be opened is the interpreter's business,
:mod:`wiros.sim.shell`). ``$``, backticks and parentheses are not special: they stay literal characters of an
argument, so ``$(reboot)`` is just a bad argument.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass, field

MAX_COMMAND_CHARS = 16384
_OPERATORS = ("&&", "||", ">>", ">&", "<&", ";", "&", "|", ">", "<", "\n")


class ShellSyntaxError(Exception):
    """A command string the router's shell cannot parse; the message is what ``sh`` prints after "syntax error:"."""


@dataclass
class SimpleCommand:
    """One command: its words and its redirections."""

    argv: list[str]
    redirects: list[tuple[int, str, str]] = field(default_factory=list)   # (fd, op, target)


@dataclass
class AndOr:
    """Commands joined by ``&&`` / ``||``, ended by ``;``, ``&`` (background) or a newline."""

    commands: list[SimpleCommand]
    joins: list[str]           # "&&" / "||" between consecutive commands
    background: bool = False


def _scan(text: str) -> list[tuple[str, str]]:
    """Split into ('words', raw text) and ('op', operator) items; operators inside quotes stay in the words."""
    items: list[tuple[str, str]] = []
    buf: list[str] = []
    i, n = 0, len(text)
    quote = ""
    while i < n:
        c = text[i]
        if quote == "'":
            buf.append(c)
            quote = "" if c == "'" else quote
            i += 1
            continue
        if quote == '"':
            buf.append(c)
            if c == "\\" and i + 1 < n:
                buf.append(text[i + 1])
                i += 2
                continue
            quote = "" if c == '"' else quote
            i += 1
            continue
        if c in "'\"":
            quote = c
            buf.append(c)
            i += 1
            continue
        if c == "\\" and i + 1 < n:
            buf.extend((c, text[i + 1]))
            i += 2
            continue
        op = next((o for o in _OPERATORS if text.startswith(o, i)), None)
        if op is None:
            buf.append(c)
            i += 1
            continue
        if op in (">", ">>", ">&", "<", "<&"):
            m = re.search(r"(?:^|\s)(\d+)$", "".join(buf))       # an IO number: "2>" but not "a2>"
            if m:
                del buf[len(buf) - len(m.group(1)):]
                items.append(("words", "".join(buf)))
                items.append(("op", m.group(1) + op))
                buf = []
                i += len(op)
                continue
        items.append(("words", "".join(buf)))
        items.append(("op", op))
        buf = []
        i += len(op)
    if quote:
        raise ShellSyntaxError("unterminated quoted string")
    items.append(("words", "".join(buf)))
    return items


def parse(text: str) -> list[AndOr]:
    """Parse a command string into and-or lists (see module docstring); raises :class:`ShellSyntaxError`."""
    if len(text) > MAX_COMMAND_CHARS:
        raise ShellSyntaxError(f"command longer than {MAX_COMMAND_CHARS} characters")
    tokens: list[tuple[str, str]] = []
    for kind, value in _scan(text):
        if kind == "op":
            tokens.append(("op", value))
        else:
            try:
                tokens.extend(("word", w) for w in shlex.split(value, posix=True))
            except ValueError as exc:
                raise ShellSyntaxError(str(exc).lower()) from None
    lists: list[AndOr] = []
    cur = AndOr([], [])
    cmd = SimpleCommand([])
    i = 0

    def finish_command(op: str) -> None:
        nonlocal cmd
        if not cmd.argv and not cmd.redirects:
            raise ShellSyntaxError(f"unexpected \"{op.strip() or 'newline'}\"")
        cur.commands.append(cmd)
        cmd = SimpleCommand([])

    while i < len(tokens):
        kind, value = tokens[i]
        if kind == "word":
            cmd.argv.append(value)
        elif value in ("&&", "||"):
            finish_command(value)
            cur.joins.append(value)
        elif value in (";", "&", "\n"):
            if cmd.argv or cmd.redirects:
                finish_command(value)
            elif cur.commands and len(cur.joins) >= len(cur.commands):
                raise ShellSyntaxError(f"unexpected \"{value.strip() or 'newline'}\"")
            elif not cur.commands and value != "\n":
                raise ShellSyntaxError(f"unexpected \"{value}\"")
            if cur.commands:
                cur.background = value == "&"
                lists.append(cur)
                cur = AndOr([], [])
        elif value == "|":
            raise ShellSyntaxError("pipes are not supported by the virtual router")
        else:  # redirection
            m = re.fullmatch(r"(\d*)(>>|>&|<&|>|<)", value)
            assert m
            fd = int(m.group(1)) if m.group(1) else (0 if m.group(2).startswith("<") else 1)
            if i + 1 >= len(tokens) or tokens[i + 1][0] != "word":
                raise ShellSyntaxError(f"unexpected redirection target after \"{value}\"")
            cmd.redirects.append((fd, m.group(2), tokens[i + 1][1]))
            i += 1
        i += 1
    if cmd.argv or cmd.redirects:
        cur.commands.append(cmd)
    if cur.commands:
        if len(cur.joins) >= len(cur.commands):
            raise ShellSyntaxError("unexpected end of file")
        lists.append(cur)
    elif cur.joins:
        raise ShellSyntaxError("unexpected end of file")
    return lists

