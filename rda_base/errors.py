"""The project's exceptions, one small hierarchy named after the domain (as python-can's
``can/exceptions.py`` and cantools' ``database/errors.py``).

Every layer raises the error of its own domain: a bad DBC is a :class:`DbcError`, a bad
vehicle parameter a :class:`ParameterError`, a corrupt log a :class:`LogError`. Only the
command line turns an :class:`RdaError` into one line and exit status 2.

Programming errors (a node built with a negative period, a replay node asked to run a bus
loop) are plain ``ValueError``/``RuntimeError``: they are bugs, not bad input, and keep their
traceback. Data faults on the bus are *state* (see ``gateway.inputs``), never exceptions.

Each error also subclasses the built-in it resembles, as python-control's do, so
``except ValueError`` keeps working.
"""

from __future__ import annotations

import errno
from typing import Final


class RdaError(Exception):
    """Base class of every error this project raises on purpose. The message is one line
    that says what was wrong and what was expected."""


class UsageError(RdaError, ValueError):
    """Bad input from the user that no narrower class below names: a wrong option, path or
    value on the command line."""


class ConfigError(UsageError):
    """A configuration value out of its range (a period, a timeout, a sensor setting)."""


class ParameterError(ConfigError):
    """A vehicle parameter that is unknown or not physical (Table 1, ``--param``)."""


class ScenarioError(UsageError):
    """An unknown scenario, or a steering or road profile that cannot be used."""


class DbcError(UsageError):
    """A DBC file that cannot be read, or that breaks the wire contract the nodes need."""


class ControllerFileError(UsageError):
    """A controller bank or exported controller that is missing or malformed."""


class LogError(UsageError):
    """A CAN log that cannot be read or does not hold what the command needs."""


class TransportError(UsageError):
    """A CAN interface or channel that cannot be opened as asked."""


class StartupError(RdaError, RuntimeError):
    """A node, hub or VM failed to start. Whatever was started has been stopped."""


class WorkerLostError(RdaError, RuntimeError):
    """A worker went away while it ran: the Dask cluster of ``--scheduler`` (its scheduler
    stopped, the connection dropped) or a local worker process (killed). What was done
    before is kept and reported."""


class FaultSpecError(UsageError):
    """An ``--inject`` fault specification that cannot be parsed or makes no sense."""


class OutputError(RdaError, RuntimeError):
    """An output (a log, a CSV, a summary, a plot) that could not be written while the command
    ran: a full disk, a read-only or failing file system. The paths themselves are checked
    before the work (``rda.outputs``); this is what the machine refused later."""


#: what the machine answers when an output cannot be stored (checked paths, later refused):
#: a full disk or quota, a read-only or failing file system, a file too large
NO_ROOM_ERRNOS: Final = frozenset(
    (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EFBIG)
)
