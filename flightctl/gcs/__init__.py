"""The MAVLink face toward ground stations (QGroundControl, MAVProxy, MAVSDK).

:class:`GcsFace` is the sans-IO state machine (``face.py``: receive, tick, dispatch; its module docstring
is the protocol's reference); :class:`GcsServer` moves its bytes over UDP (``server.py``). The runtime
feeds :class:`Telemetry` and acts on :data:`GcsRequest` values (``values.py``); ``bridge.py`` is that glue.

The face's parts, sans-IO like it: ``commands.py`` (COMMAND_LONG / COMMAND_INT), ``modes.py`` (the mode
shown, mode selection, setpoints), ``params.py`` (the parameter protocol), ``streams.py`` (the streams,
their rates, STATUSTEXT), ``link_signing.py`` (MAVLink 2 signing, SETUP_SIGNING), ``ftp.py`` (the FTP
NAK), ``inbound.py`` (addressing), ``mission_protocol.py`` (the mission microservice).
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
