"""SecOC freshness values kept across restarts, as an ECU keeps them in NVM.

A freshness value must never repeat under one key (``dbc.secoc``), and a receiver must never
accept one it has accepted before:

* the **sender** (the gateway, ``--freshness-file``) writes the value of its *next* frame
  before each frame goes out, so even a process killed between the write and the send
  resumes above everything it sent;
* the **receiver** (the actuator, ``rda vehicle --secoc-state-file``) writes the last value it
  accepted, so a restarted car does not accept a recording of an earlier drive.

Without files both start from zero, which suits one run and its replay; a receiver that has
seen an earlier run then rejects the new one (AUTH_FAILED or STALE) until it is
resynchronised: the safe direction.
"""

from __future__ import annotations

import os
from pathlib import Path

from dbc.secoc import FRESHNESS_BITS
from rda_base.errors import ConfigError

#: the highest freshness a file may start a run at: 2^40 values before the 64 bits run out
#: (3.5e2 years of frames at 100 Hz), so that no run ends in an exhausted counter
FRESHNESS_LIMIT = (1 << FRESHNESS_BITS) - (1 << 40)


class FreshnessFile:
    """A freshness counter in a small text file (one decimal number).

    ``default`` is the value when the file does not exist yet (0 for a sender's next value,
    -1 for a receiver that has accepted nothing).
    """

    def __init__(self, path: str | Path, default: int = 0) -> None:
        self.path = Path(path)
        try:
            text = self.path.read_text().strip() if self.path.exists() else str(default)
        except (OSError, ValueError) as exc:  # ValueError: not text (UnicodeDecodeError)
            raise ConfigError(
                f"freshness file {self.path}: expected one non-negative integer ({exc})"
            ) from exc
        try:
            self.start = int(text or str(default))
        except ValueError:  # its message would show the file: never echo what it holds
            raise ConfigError(
                f"freshness file {self.path}: expected one non-negative integer, but it holds "
                f"{len(text)} characters that are not one"
            ) from None
        if self.start < min(default, 0):
            raise ConfigError(f"freshness file {self.path}: expected >= 0, got {self.start}")
        if self.start >= FRESHNESS_LIMIT:  # a 64-bit counter used up: only a new key helps
            raise ConfigError(
                f"freshness file {self.path}: expected a value below 2^64 - 2^40, but got "
                f"{self.start}: the 64-bit freshness is used up, change the key"
            )
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o600)
        except OSError as exc:
            raise ConfigError(f"cannot write freshness file {self.path}: {exc.strerror}") from exc

    def save(self, value: int) -> None:
        """Record a freshness value: the sender's next one, or the receiver's last accepted."""
        data = f"{value:020d}\n".encode()
        os.pwrite(self._fd, data, 0)

    def close(self) -> None:
        os.close(self._fd)
