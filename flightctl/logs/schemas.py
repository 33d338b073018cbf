"""JSON Schemas of the flight-log channels (JSON message encoding, so Foxglove shows every field).

Every flightctl message carries ``t``: seconds since the loop started (simulated time in ``sim``, the
monotonic clock in ``fly``); the MCAP ``log_time`` is ``start_unix_ns + t`` so Foxglove shows wall dates.
Non-finite floats are written as ``null`` (JSON has no NaN). ``/pose`` and ``/pose/truth`` use the Foxglove
well-known ``foxglove.PoseInFrame`` schema.
"""

from __future__ import annotations

from typing import Any

from flightctl.messages import STAGES

NUM: dict[str, Any] = {"type": ["number", "null"]}
INT: dict[str, Any] = {"type": "integer"}
BOOL: dict[str, Any] = {"type": "boolean"}
STR: dict[str, Any] = {"type": "string"}


def _obj(props: dict[str, Any], required: list[str] | None = None, nullable: bool = False,
         title: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": ["object", "null"] if nullable else "object", "properties": props,
                           "required": list(props) if required is None else required}
    if title:
        out["title"] = title
    return out


def _xyz(nullable: bool = False) -> dict[str, Any]:
    return _obj({"x": NUM, "y": NUM, "z": NUM}, nullable=nullable)


def _rpy() -> dict[str, Any]:
    return _obj({"roll": NUM, "pitch": NUM, "yaw": NUM})


STATE = _obj({
    "t": NUM,
    "flight_state": {"type": ["string", "null"]},
    "estimate": _xyz(),
    "measured": _obj({
        "t_us": INT, "position": _xyz(), "velocity": _xyz(), "attitude": _rpy(), "battery_pct": NUM,
        "landed": BOOL, "flying": BOOL, "emergency": BOOL, "flags": INT,
        "seq": {"type": ["integer", "null"]}}, required=["t_us", "position", "velocity", "attitude", "battery_pct",
                                                         "landed", "flying", "emergency", "flags"], nullable=True),
    "truth": _obj({"position": _xyz(), "velocity": _xyz(), "attitude": _rpy(), "gamma": NUM, "wind": _xyz()},
                  nullable=True),
}, title="flightctl.State")

SETPOINT = _obj({"t": NUM, "t_us": INT, "x": NUM, "y": NUM, "z": NUM, "yaw": NUM}, title="flightctl.Setpoint")

COMMAND = _obj({
    "t": NUM, "t_us": INT, "theta_in": NUM, "phi_in": NUM, "v_z_in": NUM, "yaw_rate": NUM, "u_F": NUM,
    "hover": BOOL, "controller": {"type": ["string", "null"]}, "status": STR, "fallbacks": INT,
}, title="flightctl.Command")

FUZZY = _obj({"t": NUM, "p": NUM, "r": NUM, "u_F": NUM, "G_F": NUM, "active": BOOL}, title="flightctl.Fuzzy")

MPC_LOOP = _obj({"status": STR, "iterations": INT, "solve_us": NUM, "fallback": BOOL})
MPC = _obj({"t": NUM, "controller": {"type": ["string", "null"]},
            "loops": {"type": "object", "additionalProperties": MPC_LOOP}}, title="flightctl.Mpc")

TIMING = _obj({
    "t": NUM,
    "stage_us": _obj({s: NUM for s in STAGES}, required=[]),
    "budget_us": _obj({s: NUM for s in STAGES}),
    "over_budget": _obj({s: BOOL for s in STAGES}, required=[]),
    "total_us": NUM, "period_us": NUM, "overrun": BOOL, "lateness_us": NUM, "jitter_us": NUM,
}, title="flightctl.Timing")

EVENT = _obj({"t": NUM, "kind": STR, "detail": STR}, title="flightctl.Event")

PARAM = _obj({"t": NUM, "name": STR, "value": {}}, title="flightctl.Param")

RAW = _obj({"t": NUM, "direction": STR, "length": INT, "data_b64": STR}, title="flightctl.RawDatagram")

# Foxglove well-known schema (https://docs.foxglove.dev/docs/visualization/message-schemas/pose-in-frame)
_TIME = _obj({"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}})
POSE_IN_FRAME = _obj({
    "timestamp": _TIME,
    "frame_id": STR,
    "pose": _obj({"position": _obj({"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}),
                  "orientation": _obj({k: {"type": "number"} for k in ("x", "y", "z", "w")})}),
}, title="foxglove.PoseInFrame")

# Foxglove well-known schema for text logs (events show in the Log panel)
FOXGLOVE_LOG = _obj({
    "timestamp": _TIME, "level": {"type": "integer", "minimum": 0, "maximum": 5}, "message": STR, "name": STR,
    "file": STR, "line": {"type": "integer", "minimum": 0},
}, title="foxglove.Log")

# topic -> (schema name, JSON Schema)
CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/state": ("flightctl.State", STATE),
    "/setpoint": ("flightctl.Setpoint", SETPOINT),
    "/command": ("flightctl.Command", COMMAND),
    "/fuzzy": ("flightctl.Fuzzy", FUZZY),
    "/mpc": ("flightctl.Mpc", MPC),
    "/timing": ("flightctl.Timing", TIMING),
    "/events": ("flightctl.Event", EVENT),
    "/params": ("flightctl.Param", PARAM),
    "/link/raw": ("flightctl.RawDatagram", RAW),
    "/pose": ("foxglove.PoseInFrame", POSE_IN_FRAME),
    "/pose/truth": ("foxglove.PoseInFrame", POSE_IN_FRAME),
    "/log": ("foxglove.Log", FOXGLOVE_LOG),
}

__all__ = ["CHANNELS"]
