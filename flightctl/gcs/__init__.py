"""The MAVLink face toward ground stations (QGroundControl, MAVProxy, MAVSDK).

:class:`GcsFace` is the sans-IO state machine (``face.py``); :class:`GcsServer` moves its bytes over
UDP (``server.py``). The runtime feeds :class:`Telemetry` and acts on :data:`GcsRequest` values.
"""

from flightctl.gcs.face import (
    Arm,
    GcsFace,
    GcsRequest,
    Kill,
    Land,
    ParamSet,
    ParamSpec,
    SetMode,
    SetPosition,
    Severity,
    Takeoff,
    Telemetry,
)
from flightctl.gcs.server import GcsServer, parse_connstr

__all__ = [
    "Arm",
    "GcsFace",
    "GcsRequest",
    "GcsServer",
    "Kill",
    "Land",
    "ParamSet",
    "ParamSpec",
    "SetMode",
    "SetPosition",
    "Severity",
    "Takeoff",
    "Telemetry",
    "parse_connstr",
]
