"""Command-line choices that come from the code's own definitions, never retyped."""

from __future__ import annotations


def method_names() -> list[str]:
    """The ``--method`` choices: the values of :class:`gateway.control_law.Method`."""
    from gateway.control_law import Method

    return [m.value for m in Method]
