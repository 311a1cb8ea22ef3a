"""Which frames the car publishes in a gateway period, as SI dataclasses (:mod:`dbc.frames`).

Every periodic frame goes out at its DBC cycle time (``GenMsgCycleTime``): SteeringAngle and
ActuatorStatus every 10 ms, VehicleSpeed every 20 ms, SimTruth every period; CameraLane whenever
the camera publishes (``Measurements.camera_new``, 25 Hz). The CAN vehicle node encodes these
for the bus; the offline loop (:func:`rda.simulation.simulate`) hands them to the gateway's
input latches directly, so both feed the gateway the same frames at the same instants.
"""

from __future__ import annotations

from typing import Final

from dbc.codec import Codec
from dbc.frames import (
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Frame,
    SimTruth,
    SteeringAngle,
    VehicleSpeed,
)
from vehicle_sim.simulator import Measurements, VehicleSimulator

__all__ = ["CAMERA_QUALITY", "PERIODIC_TYPES", "FramePublisher", "publish_periods"]

#: frames sent every n-th period, n = DBC cycle time / period (CameraLane follows the camera)
PERIODIC_TYPES: Final[tuple[type[Frame], ...]] = (
    SteeringAngle,
    ActuatorStatus,
    VehicleSpeed,
    SimTruth,
)

#: the camera's quality flag in every frame: HIGH (the sensor model has no degraded image)
CAMERA_QUALITY: Final = 3


def publish_periods(codec: Codec, dt_s: float) -> dict[type[Frame], int]:
    """Every how many periods of ``dt_s`` each periodic frame goes out (its DBC cycle time).

    Raises
    ------
    ValueError
        A cycle time is not a whole number of periods.
    """
    every: dict[type[Frame], int] = {}
    for frame_type in PERIODIC_TYPES:
        cycle_s = codec.cycle_time_s(frame_type)
        ratio = cycle_s / dt_s
        n = round(ratio)
        if n < 1 or abs(n - ratio) > 1e-9:
            raise ValueError(
                f"expected {frame_type.__name__}'s cycle time {cycle_s} s to be a multiple of "
                f"the period {dt_s} s"
            )
        every[frame_type] = n
    return every


class FramePublisher:
    """The frames of period ``k`` of one simulated car.

    Raises
    ------
    ValueError
        A periodic frame's DBC cycle time is not a whole number of the simulator's periods.
    """

    __slots__ = ("every", "sim")

    def __init__(self, codec: Codec, sim: VehicleSimulator) -> None:
        self.sim = sim
        self.every = publish_periods(codec, sim.dt_s)

    def frames(self, m: Measurements, k: int, *, truth: bool = True) -> list[Frame]:
        """The frames of period ``k`` from its measurements (SimTruth only if ``truth``)."""
        every = self.every
        frames: list[Frame] = []
        if k % every[SteeringAngle] == 0:
            frames.append(SteeringAngle(m.delta_driver_rad, True))
        if m.camera_new:
            # its age at publication: the camera's latency (the first frame: plus its time held)
            frames.append(
                CameraLane(m.y_la_m, self.sim.params.x_la, CAMERA_QUALITY, True, m.camera_age_s)
            )
        if k % every[VehicleSpeed] == 0:
            frames.append(VehicleSpeed(m.speed_mps, True))
        if k % every[ActuatorStatus] == 0:
            out = m.actuator
            state = ActuatorState(int(out.mode))
            frames.append(
                ActuatorStatus(out.delta_applied_rad, state, out.saturated, out.rate_limited)
            )
        if truth and k % every[SimTruth] == 0:
            frames.append(SimTruth(self.sim.car.y_cg_m, self.sim.shadow.y_la_m))
        return frames
