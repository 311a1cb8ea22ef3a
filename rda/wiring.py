"""The one wiring of the two nodes: what a run's gateway and vehicle are built from.

:class:`NodePlan` holds the choices of one run (scenario, method, clocks, overrides, timeouts).
:func:`build_nodes` builds both nodes on their buses in this process (``rda run --transport
virtual`` and the bus tests); :func:`node_argv` gives the command lines that build the same
nodes as two processes (``rda run`` on the hub or SocketCAN, and the HIL tests). Both go
through the node packages' own builders, :func:`gateway.node.build_gateway` and
:func:`vehicle_sim.node.build_vehicle`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import can

from busnode.base import ClockMode
from dbc.codec import Codec
from gateway.node import GatewayNode, build_gateway, gateway_receive_ids
from timing.clock import Clock
from vehicle_sim.node import VehicleNode, build_vehicle, vehicle_receive_ids
from vehicle_sim.sensors import parse_sensor

#: opens a bus that receives only ``ids`` (None: everything)
BusFactory = Callable[[Sequence[int] | None], can.BusABC]


@dataclass(frozen=True)
class NodePlan:
    """What both nodes of one run are built from."""

    scenario: str = "fig10"
    method: str = "proposed"
    clock: ClockMode = "sync"
    duration_s: float | None = None
    params: tuple[str, ...] = ()  #: NAME=VALUE overrides of the true plant
    plant: str = "linear"
    #: NAME=VALUE overrides of the sensor chain (``--sensor``, vehicle_sim.sensors)
    sensors: tuple[str, ...] = ()
    controller: Path | None = None
    sync_timeout_s: float = 1.0
    #: how long the simulator waits for the gateway's hello before cycle 0 [s, wall]
    gateway_wait_s: float = 300.0
    #: the gateway keeps its SecOC freshness here (so a restarted one resumes above it)
    freshness_file: Path | None = None
    #: sensor faults the car injects (``--inject`` specs, :mod:`vehicle_sim.faults`)
    inject: tuple[str, ...] = ()
    #: the gateway's deadline supervision, (M, W): more than M of W cycles skipped is a fault
    #: (:mod:`gateway.deadlines`; None: its default)
    deadline_fault: tuple[int, int] | None = None
    #: lock step: windows (START, END) [s] of an injected gateway stall, told to both nodes
    #: (``--inject gateway-stall``, :class:`dbc.lockstep.Stalls`)
    gateway_stalls: tuple[tuple[float, float], ...] = ()


def build_plan_gateway(
    plan: NodePlan, bus: can.BusABC, codec: Codec, clock: Clock | None = None
) -> GatewayNode:
    """The gateway of ``plan`` on ``bus`` (also what a restarted gateway is built with)."""
    return build_gateway(
        bus, codec, method=plan.method, controller=plan.controller, clock=clock,
        clock_mode=plan.clock, freshness_file=plan.freshness_file,
        deadline_fault=plan.deadline_fault, stalls=plan.gateway_stalls,
    )  # fmt: skip


def build_nodes(
    plan: NodePlan,
    open_bus: BusFactory,
    codec: Codec | None = None,
    clock: Clock | None = None,
) -> tuple[GatewayNode, VehicleNode]:
    """Both nodes, each on its own bus from ``open_bus`` with its receive filter."""
    from vehicle_sim.faults import parse_sensor_fault

    codec = codec or Codec.default()
    gateway = build_plan_gateway(plan, open_bus(gateway_receive_ids(codec)), codec, clock)
    vehicle = build_vehicle(
        open_bus(vehicle_receive_ids(codec)), codec, scenario=plan.scenario,
        params=plan.params, plant=plan.plant, sensors=parse_sensor(plan.sensors),
        clock=clock, clock_mode=plan.clock,
        duration_s=plan.duration_s, sync_timeout_s=plan.sync_timeout_s,
        gateway_wait_s=plan.gateway_wait_s,
        faults=[parse_sensor_fault(spec) for spec in plan.inject],
        gateway_stalls=plan.gateway_stalls,
    )  # fmt: skip
    return gateway, vehicle


def node_argv(
    node: Literal["gateway", "vehicle"],
    plan: NodePlan,
    bus_args: Sequence[str],
    stats_path: Path | None = None,
    python: str = sys.executable,
) -> list[str]:
    """The command line that runs ``node`` of ``plan`` as its own process."""
    argv = [python, "-m", "rda.cli", node, *bus_args, "--clock", plan.clock]
    stall = "--stall" if node == "gateway" else "--gateway-stall"
    for start_s, end_s in plan.gateway_stalls:
        argv += [stall, f"{start_s!r}-{end_s!r}"]  # repr: the same float on the other side
    if node == "gateway":
        argv += ["--method", plan.method]
        if plan.controller:
            argv += ["--controller", str(plan.controller)]
        if plan.freshness_file:
            argv += ["--freshness-file", str(plan.freshness_file)]
        if plan.deadline_fault is not None:
            argv += ["--deadline-fault", "{}/{}".format(*plan.deadline_fault)]
    else:
        argv += [
            "--scenario", plan.scenario, "--plant", plan.plant,
            "--sync-timeout", str(plan.sync_timeout_s),
            "--gateway-wait", str(plan.gateway_wait_s),
        ]  # fmt: skip
        if plan.duration_s is not None:
            argv += ["--duration", str(plan.duration_s)]
        for p in plan.params:
            argv += ["--param", p]
        for s in plan.sensors:
            argv += ["--sensor", s]
        for spec in plan.inject:
            argv += ["--inject", spec]
    if stats_path is not None:
        argv += ["--stats-json", str(stats_path)]
    return argv
