"""MAVLink vehicle layer (pymavlink) and the mission sequence of the paper's experiment."""

from .mission import PHASES, Mission
from .transport import BridgeTransport, MavutilTransport, Transport, TransportError, open_transport
from .vehicle import (
    COPTER_MODES,
    TYPE_MASK_VEL_YAW,
    TYPE_MASK_VEL_YAW_RATE,
    Ack,
    Vehicle,
    VehicleCommandError,
    VehicleLinkError,
    VehicleState,
)

__all__ = [
    "Ack", "BridgeTransport", "COPTER_MODES", "MavutilTransport", "Mission", "PHASES",
    "TYPE_MASK_VEL_YAW", "TYPE_MASK_VEL_YAW_RATE", "Transport", "TransportError", "Vehicle",
    "VehicleCommandError", "VehicleLinkError", "VehicleState", "open_transport",
]
