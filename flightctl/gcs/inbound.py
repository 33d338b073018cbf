"""An inbound message as the face keeps it until its tick, and whom it must be addressed to.

Messages addressed to another system or component are ignored: most must name our system and
component (or 0, a broadcast) in target_system / target_component (:attr:`To.COMPONENT`); SET_MODE
names a system only (:attr:`To.SYSTEM`); TIMESYNC and PING are taken from anyone (:attr:`To.ANYONE`;
PING is answered only when its target_system is 0). The face's dispatch table
(``GcsFace._inbound_handlers``) gives each handled type its rule.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

from flightctl.gcs.values import Addr
from protocols.mavlink import mavlink2

m = mavlink2

MISSION_MESSAGES = (  # every one goes to the mission protocol
    m.MAVLink_mission_request_list_message, m.MAVLink_mission_count_message, m.MAVLink_mission_clear_all_message,
    m.MAVLink_mission_item_int_message, m.MAVLink_mission_item_message, m.MAVLink_mission_request_int_message,
    m.MAVLink_mission_request_message, m.MAVLink_mission_ack_message, m.MAVLink_mission_set_current_message,
)


class To(Enum):
    """Whom an inbound message must be addressed to for the face to handle it."""

    COMPONENT = "component"  # target_system and target_component: ours or 0 (broadcast)
    SYSTEM = "system"  # target_system: ours or 0
    ANYONE = "anyone"  # no addressing check (the handler may have its own)


def addressed(msg: Any, to: To, sysid: int, compid: int) -> bool:
    """True when ``msg`` is addressed to system ``sysid``, component ``compid`` as ``to`` requires."""
    if to is To.ANYONE:
        return True
    if msg.target_system not in (0, sysid):
        return False
    return to is To.SYSTEM or msg.target_component in (0, compid)


@dataclass
class Inbound:
    """A message as it arrived: from ``addr`` at ``now_us``."""

    msg: Any
    addr: Addr
    now_us: int

    @property
    def src(self) -> tuple[int, int]:
        """The sender's (sysid, compid)."""
        return self.msg.get_srcSystem(), self.msg.get_srcComponent()
