"""The project's small exception hierarchy.

Configuration and usage mistakes are exceptions; data faults on the bus are *state*
(see ``gateway.inputs``), never exceptions.
"""

from __future__ import annotations


class RdaError(Exception):
    """Base class of every error this project raises on purpose."""


class UsageError(RdaError, ValueError):
    """Bad input from the user: a wrong option, file, value or name.

    The message is one line that says what was wrong and what was expected. The CLI prints
    it and exits with status 2.
    """


class StartupError(RdaError, RuntimeError):
    """A node, hub or VM failed to start. Whatever was started has been stopped."""
