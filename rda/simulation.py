"""The offline closed loop, ``rda simulate``: the vehicle simulator's core and the gateway's
application in one process, exchanging frames once per gateway period (zero-order hold).

Each period the car's frames (:class:`vehicle_sim.publisher.FramePublisher`, at their DBC cycle
times) go straight into the gateway's input latches, with their E2E checks passed and no wire
quantisation, and :class:`gateway.ecu.GatewayEcu` runs the cycle: E2E state machines,
plausibility, the control law, the mode machine and the limits, the same object the CAN gateway
runs. The actuator takes the correction when it says ``active``, as on the bus.

The truth plant runs at ``plant_dt_s`` (1 kHz by default); a shadow plant driven by the
driver alone gives the driver's true desired path ``y_la_d`` (eq. 11).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from busnode.cli import check_duration
from dbc.codec import Codec, Decoded, GatewayCorrection
from dbc.e2e import Counter
from dbc.frames import RELEASE_RAD
from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import ControllerBank, load_bank
from gateway.ecu import GatewayEcu
from gateway.inputs import INPUT_TYPES, GatewayInputs
from gateway.modes import DEFAULT_MODE_CONFIG, ModeConfig
from rda.trace import Trace, summarize
from rda_base.errors import UsageError
from vehicle_model.highway import HIGHWAY
from vehicle_model.params import NOMINAL, VehicleParams
from vehicle_sim.actuator import ActuatorConfig
from vehicle_sim.publisher import FramePublisher
from vehicle_sim.scenarios import Scenario
from vehicle_sim.sensors import SensorChain
from vehicle_sim.simulator import PLANT_DT_S, VehicleSimulator

#: the most gateway periods one run keeps a trace of (~28 h at 10 ms, ~0.6 GB)
MAX_TRACE_STEPS: Final = 10_000_000


@functools.cache
def packaged_codec() -> Codec:
    """The codec of the packaged DBC, loaded once per process (its cycle times)."""
    return Codec.default()


@dataclass
class SimResult:
    scenario: Scenario
    method: Method
    params: VehicleParams
    trace: Trace
    summary: dict[str, Any]


class TraceRecorder:
    """Collects one row per gateway period."""

    def __init__(self, steps: int) -> None:
        self.names = (
            "t", "dd", "dc", "ycg", "yla", "est", "true", "ycg_true", "applied", "cam", "mode",
            "request", "active",
        )  # fmt: skip
        self.cols = {k: np.full(steps, np.nan) for k in self.names}
        self.k = 0

    def add(self, **row: float) -> None:
        for name, value in row.items():
            self.cols[name][self.k] = value
        self.k += 1

    def trace(self) -> Trace:
        c = {k: v[: self.k] for k, v in self.cols.items()}
        return trace_from_columns(c["t"], c)


def trace_from_columns(t_s: Any, c: dict[str, Any]) -> Trace:
    """A :class:`Trace` from the recorder's short column names (the offline and batch loops)."""
    return Trace(
        t_s=t_s,
        delta_driver_rad=c["dd"],
        delta_correction_rad=c["dc"],
        y_cg_m=c["ycg"],
        y_la_m=c["yla"],
        y_la_desired_est_m=c["est"],
        y_la_desired_true_m=c["true"],
        extra={
            "y_cg_desired_true_m": c["ycg_true"],
            "delta_applied_rad": c["applied"],
            "y_la_camera_m": c["cam"],  # what the gateway got: latency, hold, noise
            **({"gateway_mode": c["mode"]} if "mode" in c else {}),
            **({"delta_request_rad": c["request"]} if "request" in c else {}),
            **({"correction_active": c["active"]} if "active" in c else {}),
        },
    )


def simulate(
    scenario: Scenario,
    method: Method | str = Method.PROPOSED,
    params: VehicleParams = NOMINAL,
    bank: ControllerBank | None = None,
    plant: str = "linear",
    plant_dt_s: float = PLANT_DT_S,
    duration_s: float | None = None,
    actuator: ActuatorConfig | None = None,
    sensors: SensorChain | None = None,
    y_L_m: float = HIGHWAY.safe_limit_m,
    road_border_m: float = HIGHWAY.road_border_m,
    mode_config: ModeConfig = DEFAULT_MODE_CONFIG,
    quantise: bool = False,
    anti_windup: bool = True,
) -> SimResult:
    """Simulate ``scenario`` in closed loop.

    ``params`` are the *true* plant's; the law's estimator keeps the nominal reduced model.
    ``sensors`` is the camera and actuator chain (:mod:`vehicle_sim.sensors`; its default when
    None); ``actuator``, if given, replaces the chain's actuator settings. With ``quantise``
    every frame goes through the codec both ways (encoded with its E2E counter and CRC, then
    decoded), the car's and the gateway's alike: the run a lock-step bus run gives bit for bit.
    ``anti_windup=False`` runs the law without it (:attr:`LawConfig.anti_windup`), to compare.
    """
    wall0 = time.perf_counter()
    bank = bank or load_bank()
    method = Method(method)
    duration = scenario.duration_s if duration_s is None else duration_s
    check_duration(duration)
    sim = VehicleSimulator(scenario, params, bank.dt_s, plant, plant_dt_s, actuator, sensors)
    law = ControlLaw(bank, LawConfig(method=method, y_L_m=y_L_m, anti_windup=anti_windup))
    codec = packaged_codec()
    inputs = GatewayInputs(codec)
    ecu = GatewayEcu(law, inputs, mode_config)
    publisher = FramePublisher(codec, sim)
    counters = {t: Counter() for t in INPUT_TYPES}
    steps = sim.duration_steps(duration)
    if steps < 1:
        raise UsageError(
            f"duration {duration:g} s is shorter than one gateway period; expected at least "
            f"{bank.dt_s:g} s"
        )
    if steps > MAX_TRACE_STEPS:  # the trace is kept in memory, ~60 bytes a period
        raise UsageError(
            f"duration {duration:g} s is {steps} gateway periods; expected at most "
            f"{MAX_TRACE_STEPS} ({MAX_TRACE_STEPS * bank.dt_s:g} s), the trace kept in memory"
        )
    rec = TraceRecorder(steps)
    for k in range(steps):
        m = sim.measure()
        for frame in publisher.frames(m, k, truth=False):
            frame_type = type(frame)
            counter = counters[frame_type].next()
            if quantise:
                decoded = codec.decode(codec.encode(frame, counter))
                assert decoded is not None
            else:
                decoded = Decoded(frame_type, frame, counter, True, True)
            inputs.update(decoded, m.t_s)
        out = ecu.cycle(m.t_s)
        delta_c = out.correction_rad
        if quantise:
            delta_c = _on_the_wire(codec, delta_c, out.active)
        rec.add(
            t=m.t_s,
            dd=m.delta_driver_rad,
            dc=delta_c,
            ycg=sim.car.y_cg_m,
            yla=sim.car.y_la_m,
            est=float(law.y_la_desired_est_m),
            true=sim.shadow.y_la_m,
            ycg_true=sim.shadow.y_cg_m,
            applied=m.delta_applied_rad,
            cam=m.y_la_m,
            mode=float(out.mode),
            request=out.request_rad,
            active=float(out.active),
        )
        # the actuator as the vehicle node drives it: GWC_Active = 0 releases (commands zero)
        sim.advance(delta_c if out.active else RELEASE_RAD)
    trace = rec.trace()
    summary = summarize(trace, y_L_m, road_border_m, max_abs_y_cg_m=sim.max_abs_y_cg_m)
    summary.update(
        scenario=scenario.name,
        method=method.value,
        plant=plant,
        params=params_json(params),
        controller=bank.variant,
        sensors=dataclasses.asdict(sim.sensors),
        wall_time_s=time.perf_counter() - wall0,
    )
    return SimResult(scenario, method, params, trace, summary)


def _on_the_wire(codec: Codec, correction_rad: float, active: bool) -> float:
    """The correction as the actuator decodes it from GatewayCorrection."""
    decoded = codec.decode(codec.encode(GatewayCorrection(correction_rad, active), 0))
    assert decoded is not None and isinstance(decoded.frame, GatewayCorrection)
    return decoded.frame.delta_correction_rad


def params_json(p: VehicleParams) -> dict[str, float]:
    return {"m": p.m, "Iz": p.Iz, "Cf": p.Cf, "Cr": p.Cr, "u": p.u}
