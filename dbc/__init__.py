"""The wire contract (``rda.dbc``) and the one codec both CAN nodes use."""

from dbc.codec import (
    FRAME_TYPES,
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Codec,
    Decoded,
    Faults,
    Frame,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    SimSync,
    SimTruth,
    SteeringAngle,
    VehicleSpeed,
    load_database,
)
from dbc.e2e import Counter, E2EReceiver, E2EStatus

__all__ = [
    "FRAME_TYPES",
    "ActuatorState",
    "ActuatorStatus",
    "CameraLane",
    "Codec",
    "Counter",
    "Decoded",
    "E2EReceiver",
    "E2EStatus",
    "Faults",
    "Frame",
    "GatewayCorrection",
    "GatewayMode",
    "GatewayStatus",
    "SimSync",
    "SimTruth",
    "SteeringAngle",
    "VehicleSpeed",
    "load_database",
]
