"""The SecOC sender's freshness value, kept across restarts (as an ECU keeps it in NVM).

A freshness value must never repeat under one key (``dbc.secoc``). A gateway that restarts
resumes from its file: the value of the *next* frame is written before each frame goes out, so
even a process killed between the write and the send resumes above everything it sent. Without
a file a gateway starts at 0, which suits one run and its replay; a receiver that has seen an
earlier run then rejects the new one (AUTH_FAILED or STALE) until it is resynchronised, which
is the safe direction.
"""

from __future__ import annotations

import os
from pathlib import Path

from rda_base.errors import ConfigError


class FreshnessFile:
    """A freshness counter in a small text file (one decimal number)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            text = self.path.read_text().strip() if self.path.exists() else "0"
            self.start = int(text or "0")
        except (OSError, ValueError) as exc:
            raise ConfigError(
                f"freshness file {self.path}: expected one non-negative integer ({exc})"
            ) from exc
        if self.start < 0:
            raise ConfigError(f"freshness file {self.path}: expected >= 0, got {self.start}")
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o600)
        except OSError as exc:
            raise ConfigError(f"cannot write freshness file {self.path}: {exc.strerror}") from exc

    def save(self, next_freshness: int) -> None:
        """Record the freshness value the next frame will carry."""
        data = f"{next_freshness:020d}\n".encode()
        os.pwrite(self._fd, data, 0)

    def close(self) -> None:
        os.close(self._fd)
