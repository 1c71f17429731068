"""Typed parameter tables shared by the nodes and their YAML files (ROS-free).

A node declares ``PARAMETERS = {name: (default, description)}``; the default's type is the parameter's type.
"""

from __future__ import annotations

from typing import Any, Mapping


def coerce_types(parameters: Mapping[str, tuple[Any, str]], values: Mapping[str, Any]) -> tuple[dict, list[str]]:
    """Fill defaults and check every value has its default's type (an int is accepted for a float).

    Returns the completed values and the list of problems (empty when all are fine)."""
    out = dict(values)
    problems: list[str] = []
    for name, (default, _) in parameters.items():
        want = type(default)
        got = out.get(name, default)
        if want is float and isinstance(got, int) and not isinstance(got, bool):
            got = float(got)
        if type(got) is not want:
            problems.append(f"{name} must be {want.__name__}, got {got!r}")
        out[name] = got
    return out, problems
