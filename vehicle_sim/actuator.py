"""The steering actuator that applies the gateway's correction, and guards itself.

Latency (a FIFO of gateway periods), then a rate limit, then saturation. A command that is
missing, stale or invalid for longer than ``timeout_s`` is replaced by zero: the actuator
does not trust the gateway.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum


class ActuatorMode(IntEnum):
    IDLE = 0
    ACTIVE = 1
    TIMEOUT_ZERO = 2
    FAULT = 3


@dataclass(frozen=True)
class ActuatorConfig:
    max_angle_rad: float = math.radians(5.0)  #: authority: +-5 deg of front-wheel angle
    max_rate_rad_s: float = math.radians(40.0)  #: slew limit
    latency_periods: int = 0  #: command-to-wheel delay in gateway periods
    timeout_s: float = 0.05  #: no valid command for this long -> zero correction


@dataclass(init=False)
class ActuatorOutput:
    delta_applied_rad: float
    mode: ActuatorMode
    saturated: bool
    rate_limited: bool

    def __init__(  # written out, as the frames' (dbc.frames)
        self, delta_applied_rad: float, mode: ActuatorMode, saturated: bool, rate_limited: bool
    ) -> None:
        self.delta_applied_rad = delta_applied_rad
        self.mode = mode
        self.saturated = saturated
        self.rate_limited = rate_limited


class Actuator:
    """Stepped once per gateway period ``dt_s``."""

    def __init__(self, config: ActuatorConfig, dt_s: float) -> None:
        self.config = config
        self.dt_s = dt_s
        self.reset()

    def reset(self) -> None:
        self._pipe: deque[float] = deque([0.0] * self.config.latency_periods)
        self._applied = 0.0
        self._since_valid_s = math.inf
        self._last_cmd = 0.0
        self.output = ActuatorOutput(0.0, ActuatorMode.IDLE, False, False)

    def step(self, command_rad: float | None) -> ActuatorOutput:
        """Advance one period with this period's command (None: none or invalid arrived)."""
        cfg = self.config
        if command_rad is not None and math.isfinite(command_rad):
            self._last_cmd = command_rad
            self._since_valid_s = 0.0
        else:
            self._since_valid_s += self.dt_s
        timed_out = self._since_valid_s > cfg.timeout_s
        target = 0.0 if timed_out else self._last_cmd
        self._pipe.append(target)
        target = self._pipe.popleft()
        step_max = cfg.max_rate_rad_s * self.dt_s
        rate_limited = abs(target - self._applied) > step_max
        moved = min(max(target - self._applied, -step_max), step_max)
        applied = self._applied + moved
        saturated = abs(applied) > cfg.max_angle_rad
        applied = min(max(applied, -cfg.max_angle_rad), cfg.max_angle_rad)
        self._applied = applied
        if timed_out:
            mode = ActuatorMode.TIMEOUT_ZERO
        elif applied != 0.0:
            mode = ActuatorMode.ACTIVE
        else:
            mode = ActuatorMode.IDLE
        self.output = ActuatorOutput(applied, mode, saturated, rate_limited)
        return self.output
