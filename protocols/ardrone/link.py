"""The AR.Drone link as both roles see it: ports, timing constants, navdata modes, and how
:class:`~.client.ClientSession` (flightctl) and :class:`~.drone.DroneSession` (the SITL's emulated
drone) work together.

Both are sans-IO state machines, h11 style: neither touches a socket, a clock or a thread. Bytes
come in through ``receive_*`` methods, time comes in as ``now_us`` (microseconds, any monotonic
origin), and bytes to send come back as return values. What happened is read with
``next_event()``, which returns an event object (:mod:`.events`) or None when there is nothing
more. The same codec (:mod:`.at`, :mod:`.navdata`) serves both roles, so the two sessions can be
wired together in memory for tests.

Theory of operation
-------------------

Ports: AT commands go client -> drone UDP 5556, navdata drone -> client UDP 5554, sent to the
address the navdata request came from. Which socket to use is the caller's business; the
client calls tell it (:meth:`ClientSession.wakeup` is for the navdata port, everything else
for the AT port).

Bootstrap (dev guide 7.1.2, SDK ``ardrone_navdata_client.c``, node-ar-drone ``Client``)::

    client                                     drone
    wakeup() 01 00 00 00  --- 5554 --->        (any payload starts the stream)
                          <--- 5554 ---        bootstrap navdata: state bit 11, no options
    CONFIG general:navdata_demo TRUE --->      mode DEMO (bit 10 = 1, bit 11 = 0), bit 6 = 1
                          <--- 5554 ---        demo navdata, bit 6 set (the CONFIG ACK)
    CTRL=seq,5,0          --- 5556 --->        bit 6 = 0
    BootstrapComplete

CONFIG handshake (both roles): the drone sets state bit 6 (``COMMAND``) after processing a
CONFIG and clears it on ``AT*CTRL=<seq>,5,0``. The client serialises CONFIGs on that handshake
like node-ar-drone does: one in flight; wait for bit 6 = 1, send CTRL 5, wait for bit 6 = 0,
then the next. If bit 6 is already set before a CONFIG is sent (it survives a client restart,
forum thread 4546), the client clears it first so that a stale bit is not taken for an ACK.
Each wait times out after ``ack_timeout_us`` (node's 500 ms) and is retried.

Watchdogs (dev guide 6 and 7.1.2; SDK ``ardrone_tool.c``). The drone, from the arrival times of
well-formed AT traffic:

* sets state bit 30 (``COM_WATCHDOG``) after more than 50 ms without a command, and at boot
  (both real bootstrap captures show it); only ``AT*COMWDG`` clears it. That is our reading of
  the SDK client, which sends COMWDG when it sees bit 30, and of node-ar-drone's capture, where
  bit 30 is set although node streams every 30 ms but never sends COMWDG **(inferred)**;
* after 2 s without a command considers the link lost: state bit 13 (``COM_LOST``) and a
  :class:`ComLost` event (the firmware should hover, minor state ``HOVERING_LOST_COM``);
* after ``general:com_watchdog`` more seconds (default 2, ``COM_INPUT_LANDING_TIME``) a
  :class:`ComLostLanding` event (the firmware should land) **(inferred from the hover minor
  states)**. Any command ends the loss (:class:`ComRestored`).

The client answers bit 30 with ``AT*COMWDG`` (at most every ``comwdg_interval_us``), and sends
a COMWDG keep-alive whenever nothing else went out for ``keepalive_us`` (default 40 ms, below
the 50 ms of bit 30), provided :meth:`ClientSession.tick`, :meth:`~ClientSession.cycle` or
:meth:`~ClientSession.poll` is called often enough. A control loop uses ``cycle`` (one datagram
per cycle, consecutive seqs) and ``poll`` between cycles; ``request_ref`` repeats a take-off,
land or emergency REF in every cycle until navdata confirms it.

Choices where the sources disagree (see also the :mod:`.at` and :mod:`.navdata` docstrings):

* CONFIG ACK is ``AT*CTRL=<seq>,5,0`` (SDK, node), not the dev guide's ``AT*CTRL=0``.
* The drone accepts any navdata request payload (SDK int32 1, node single byte 1); the client
  sends the SDK's ``01 00 00 00``.
* The client sends ``general:navdata_demo`` after the *first* navdata packet, bootstrap or not
  (node sends it unconditionally, the ``ardrone`` packages even before requesting navdata), so
  it also works against a drone that already left bootstrap. If a READY client sees bootstrap
  navdata again (the drone rebooted), it bootstraps again and emits a new
  :class:`BootstrapComplete`. ``ConfigIds`` pairing before each
  CONFIG (SDK multiconfig) is optional (``config_ids=``); none of the third-party clients send it.
* AT sequence numbers: the client starts at 1; the drone accepts the first command whatever
  its seq (node starts at 0), then only larger seqs, and seq 1 always (a reset).
* REF is latched (node resends it every 30 ms, the Python clients send it once): bit 9 is a
  level, :class:`Takeoff` / :class:`Land` fire on its changes; bit 8 fires :class:`Emergency` on
  each 0 -> 1 change, which means "toggle": enter emergency when flying normally, leave it when
  in emergency (the firmware knows which). Repeating bit 8 (node) therefore toggles once.
* PCMD with flag bit 0 clear means hover: :class:`Move` then carries zeros and ``hover=True``.
  Values outside [-1, 1] are clamped in :class:`Move` (the raw command is kept).
* Navdata sequence (client): a packet is dropped if its seq is not larger than the last one,
  except after a receive timeout, in bootstrap, or when bit 30 is set (the SDK's rules). The
  drone's counter starts at 1 and never goes back (node never resets its filter).
* The client requires the navdata checksum (``require_checksum=True``, as node and pyardrone);
  the emulated drone always sends it and never sends option tag 27.
"""

from __future__ import annotations

import enum
from typing import Final

from .navdata import DroneState, OptionTag

__all__ = [
    "COM_INPUT_LANDING_TIME_S",
    "COM_LOST_US",
    "COM_WATCHDOG_BIT_US",
    "DEFAULT_NAVDATA_OPTIONS",
    "DEMO_PERIOD_US",
    "FULL_PERIOD_US",
    "NAVDATA_REQUEST",
    "NavdataMode",
]

NAVDATA_REQUEST: Final[bytes] = b"\x01\x00\x00\x00"
"""The navdata wake-up/request payload (SDK: int32 1 = unicast)."""

COM_WATCHDOG_BIT_US: Final[int] = 50_000
"""No AT traffic for more than this sets state bit 30, microseconds (dev guide 7.1.2)."""
COM_LOST_US: Final[int] = 2_000_000
"""No AT traffic for this long means the link is lost, microseconds (dev guide 6)."""
COM_INPUT_LANDING_TIME_S: Final[int] = 2
"""Default ``general:com_watchdog``: seconds of lost link before landing (SDK)."""
DEMO_PERIOD_US: Final[int] = 66_667
"""Navdata period in demo (and bootstrap) mode, about 15 Hz, microseconds."""
FULL_PERIOD_US: Final[int] = 5_000
"""Navdata period in full mode, 200 Hz, microseconds."""
DEFAULT_NAVDATA_OPTIONS: Final[int] = (1 << OptionTag.DEMO) | (1 << OptionTag.VISION_DETECT)
"""Default ``general:navdata_options`` mask (SDK ``config_keys.h``)."""


class NavdataMode(enum.Enum):
    """What the drone streams: header only (bootstrap), demo options, or everything (full)."""

    BOOTSTRAP = "bootstrap"
    DEMO = "demo"
    FULL = "full"

    @classmethod
    def of(cls, state: DroneState) -> NavdataMode:
        """The mode a navdata packet's state bits 10 (demo) and 11 (bootstrap) announce."""
        if DroneState.NAVDATA_BOOTSTRAP in state:
            return cls.BOOTSTRAP
        return cls.DEMO if DroneState.NAVDATA_DEMO in state else cls.FULL
