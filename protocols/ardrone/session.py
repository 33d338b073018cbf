"""Sans-IO AR.Drone link state machines, h11 style: :class:`ClientSession`, :class:`DroneSession`.

Neither class touches a socket, a clock or a thread. Bytes come in through ``receive_*``
methods, time comes in as ``now_us`` (microseconds, any monotonic origin), and bytes to send
come back as return values. What happened is read with ``next_event()``, which returns an event
object or None when there is nothing more. The same codec (:mod:`.at`, :mod:`.navdata`) serves
both roles, so the two sessions can be wired together in memory for tests.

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
the 50 ms of bit 30), provided :meth:`ClientSession.tick` is called often enough.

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
import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Final

from .at import (
    MAX_DATAGRAM,
    AtCommand,
    AtParseError,
    Calib,
    Comwdg,
    Config,
    ConfigIds,
    Ctrl,
    CtrlMode,
    Ftrim,
    Pcmd,
    PcmdFlag,
    PcmdMag,
    Ref,
    SequenceCounter,
    SequenceFilter,
    _pack_chunks,
    parse_command,
    split_datagram,
)
from .navdata import (
    HEALTHY_STATE,
    DroneState,
    Navdata,
    NavdataDemo,
    NavdataError,
    NavdataOption,
    OptionTag,
    Time,
    decode_navdata,
    encode_navdata,
)

__all__ = [
    "NAVDATA_REQUEST",
    "BootstrapComplete",
    "Calibrate",
    "ClientEvent",
    "ClientSession",
    "ClientState",
    "ComLost",
    "ComLostLanding",
    "ComRestored",
    "CommandReceived",
    "ConfigAck",
    "ConfigRequested",
    "ConfigSet",
    "ConfigTimeout",
    "CtrlAck",
    "DroneEvent",
    "DroneSession",
    "Emergency",
    "FlatTrim",
    "Land",
    "Malformed",
    "Move",
    "NavdataMode",
    "NavdataReceived",
    "NavdataRequested",
    "NavdataTimeout",
    "SequenceRejected",
    "Takeoff",
    "WatchdogReset",
    "WatchdogSet",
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

_SESSION_BITS: Final[DroneState] = (
    DroneState.COMMAND
    | DroneState.NAVDATA_DEMO
    | DroneState.NAVDATA_BOOTSTRAP
    | DroneState.COM_LOST
    | DroneState.COM_WATCHDOG
)


class NavdataMode(enum.Enum):
    """What the drone streams: header only (bootstrap), demo options, or everything (full)."""

    BOOTSTRAP = "bootstrap"
    DEMO = "demo"
    FULL = "full"


def _mode_of(state: DroneState) -> NavdataMode:
    if DroneState.NAVDATA_BOOTSTRAP in state:
        return NavdataMode.BOOTSTRAP
    return NavdataMode.DEMO if DroneState.NAVDATA_DEMO in state else NavdataMode.FULL


# --------------------------------------------------------------------------------------------
# Events. Frozen values; don't subclass them.


@dataclass(frozen=True, slots=True)
class Malformed:
    """The peer sent bytes we could not decode (either role). ``data`` is at most 64 bytes."""

    reason: str
    data: bytes = b""


@dataclass(frozen=True, slots=True)
class NavdataReceived:
    """Client: a valid, in-order navdata packet arrived at ``now_us``."""

    navdata: Navdata
    now_us: int


@dataclass(frozen=True, slots=True)
class BootstrapComplete:
    """Client: the navdata mode is set (``demo`` True = demo mode) and acknowledged."""

    demo: bool
    now_us: int


@dataclass(frozen=True, slots=True)
class ConfigAck:
    """Client: the drone acknowledged ``AT*CONFIG key=value`` (state bit 6 rose)."""

    key: str
    value: str


@dataclass(frozen=True, slots=True)
class ConfigTimeout:
    """Client: no acknowledgement for ``key=value`` after all retries; it was dropped."""

    key: str
    value: str


@dataclass(frozen=True, slots=True)
class WatchdogSet:
    """Client: navdata shows the communication watchdog bit (30); a COMWDG will go out on the
    next :meth:`ClientSession.tick`."""

    now_us: int


@dataclass(frozen=True, slots=True)
class NavdataTimeout:
    """Client: no valid navdata for ``silence_us`` microseconds; re-send :meth:`wakeup`."""

    silence_us: int


ClientEvent = (
    NavdataReceived
    | BootstrapComplete
    | ConfigAck
    | ConfigTimeout
    | WatchdogSet
    | NavdataTimeout
    | Malformed
)
"""Everything :meth:`ClientSession.next_event` returns."""


@dataclass(frozen=True, slots=True)
class NavdataRequested:
    """Drone: a packet arrived on the navdata port; stream navdata to its source."""

    payload: bytes


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Drone: REF bit 9 went 0 -> 1 (take off)."""


@dataclass(frozen=True, slots=True)
class Land:
    """Drone: REF bit 9 went 1 -> 0 (land)."""


@dataclass(frozen=True, slots=True)
class Emergency:
    """Drone: REF bit 8 went 0 -> 1: toggle emergency (cut motors if flying normally, reset if
    in emergency)."""


@dataclass(frozen=True, slots=True)
class Move:
    """Drone: a PCMD or PCMD_MAG, as the firmware should apply it.

    ``roll``, ``pitch``, ``gaz``, ``yaw`` are fractions clamped to [-1, 1] of
    ``control:euler_angle_max`` (rad), ``control_vz_max`` (mm/s) and ``control_yaw`` (rad/s);
    all zero when ``hover`` (flag bit 0 clear). ``psi`` and ``psi_accuracy`` (clamped fractions)
    are None for a plain PCMD. ``command`` is the command as received.
    """

    hover: bool
    roll: float
    pitch: float
    gaz: float
    yaw: float
    combined_yaw: bool
    absolute_control: bool
    psi: float | None
    psi_accuracy: float | None
    command: Pcmd

    @classmethod
    def from_command(cls, cmd: Pcmd) -> Move:
        """Interpret a received PCMD/PCMD_MAG."""
        hover = not cmd.progressive
        values = (cmd.roll, cmd.pitch, cmd.gaz, cmd.yaw)
        r, p, g, y = (0.0, 0.0, 0.0, 0.0) if hover else tuple(_clamp(v) for v in values)
        mag = cmd if isinstance(cmd, PcmdMag) else None
        return cls(
            hover=hover,
            roll=r,
            pitch=p,
            gaz=g,
            yaw=y,
            combined_yaw=bool(cmd.flags & PcmdFlag.COMBINED_YAW),
            absolute_control=bool(cmd.flags & PcmdFlag.ABSOLUTE_CONTROL),
            psi=None if mag is None else _clamp(mag.psi),
            psi_accuracy=None if mag is None else _clamp(mag.psi_accuracy),
            command=cmd,
        )


@dataclass(frozen=True, slots=True)
class FlatTrim:
    """Drone: AT*FTRIM (flat trim; only valid on the ground)."""


@dataclass(frozen=True, slots=True)
class Calibrate:
    """Drone: AT*CALIB for ``device`` (0 = magnetometer; only valid in flight)."""

    device: int


@dataclass(frozen=True, slots=True)
class ConfigSet:
    """Drone: AT*CONFIG ``key=value`` was processed (state bit 6 is now set)."""

    key: str
    value: str


@dataclass(frozen=True, slots=True)
class CtrlAck:
    """Drone: AT*CTRL mode 5, the CONFIG acknowledgement (state bit 6 is now clear)."""


@dataclass(frozen=True, slots=True)
class ConfigRequested:
    """Drone: AT*CTRL mode 4 (send the config file on TCP 5559) or 6 (custom config IDs)."""

    mode: int


@dataclass(frozen=True, slots=True)
class WatchdogReset:
    """Drone: AT*COMWDG (state bit 30 is now clear)."""


@dataclass(frozen=True, slots=True)
class CommandReceived:
    """Drone: any other accepted command (LED, ANIM, CONFIG_IDS, other CTRL modes, unknown)."""

    command: AtCommand


@dataclass(frozen=True, slots=True)
class SequenceRejected:
    """Drone: ``command`` was dropped because its seq is not above ``last_seq``."""

    command: AtCommand
    last_seq: int | None


@dataclass(frozen=True, slots=True)
class ComLost:
    """Drone: no AT command for ``silence_us`` (>= 2 s): hover, state bit 13 set."""

    silence_us: int


@dataclass(frozen=True, slots=True)
class ComLostLanding:
    """Drone: the link stayed lost ``general:com_watchdog`` seconds more: land."""

    silence_us: int


@dataclass(frozen=True, slots=True)
class ComRestored:
    """Drone: AT commands arrive again after a :class:`ComLost` lasting ``silence_us``."""

    silence_us: int


DroneEvent = (
    NavdataRequested
    | Takeoff
    | Land
    | Emergency
    | Move
    | FlatTrim
    | Calibrate
    | ConfigSet
    | CtrlAck
    | ConfigRequested
    | WatchdogReset
    | CommandReceived
    | SequenceRejected
    | ComLost
    | ComLostLanding
    | ComRestored
    | Malformed
)
"""Everything :meth:`DroneSession.next_event` returns."""


def _clamp(x: float) -> float:
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x


def _snippet(data: bytes) -> bytes:
    return bytes(data[:64])


# --------------------------------------------------------------------------------------------
# Client


class ClientState(enum.Enum):
    """Where :class:`ClientSession` is in the bootstrap."""

    IDLE = "idle"
    """No navdata received yet (send :meth:`ClientSession.wakeup`)."""
    BOOTSTRAPPING = "bootstrapping"
    """Navdata flows; the navdata mode CONFIG is being acknowledged."""
    READY = "ready"
    """Mode set and acknowledged; navdata carries the requested options."""


class _CfgPhase(enum.Enum):
    IDLE = 0
    PRE_CLEAR = 1  # bit 6 was set before sending: CTRL 5 sent, waiting for it to clear
    WAIT_ACK = 2  # CONFIG sent, waiting for bit 6 = 1
    WAIT_CLEAR = 3  # acked, CTRL 5 sent, waiting for bit 6 = 0


@dataclass(frozen=True, slots=True)
class _PendingConfig:
    key: str
    value: str
    bootstrap: bool = False


class ClientSession:
    """The flightctl side of the AR.Drone link (bootstrap, CONFIG handshake, watchdog).

    Typical use by a link::

        s = ClientSession()
        nav_sock.sendto(s.wakeup(now), (host, 5554))
        loop:
            s.receive_navdata(nav_sock.recv(4096), now)     # when something arrived
            while (ev := s.next_event()) is not None: ...
            for d in s.send(Pcmd(0, PcmdFlag.PROGRESSIVE, roll, pitch, gaz, yaw), now):
                at_sock.sendto(d, (host, 5556))
            for d in s.tick(now): at_sock.sendto(d, (host, 5556))
            if s.wakeup_due(now): nav_sock.sendto(s.wakeup(now), (host, 5554))

    Parameters (times in microseconds)
    ----------------------------------
    demo:
        Request demo navdata (15 Hz, ``general:navdata_demo=TRUE``) or full (200 Hz, FALSE).
    config_ids:
        ``(session, user, application)`` IDs to send as AT*CONFIG_IDS before every CONFIG, or
        None (the default: single-config drones need none).
    ack_timeout_us, config_retries:
        How long to wait for each step of the CONFIG handshake, and how many times to send a
        CONFIG before giving up with :class:`ConfigTimeout` (the bootstrap CONFIG is retried
        forever).
    keepalive_us:
        Send AT*COMWDG when nothing else was sent for this long.
    comwdg_interval_us:
        Minimum interval between COMWDGs sent in answer to state bit 30.
    navdata_timeout_us:
        Silence after which :class:`NavdataTimeout` is emitted and the navdata sequence filter
        is reset (SDK: 1 s).
    wakeup_interval_us:
        :meth:`wakeup_due` becomes True after this long without navdata since the last wake-up.
    require_checksum:
        Reject navdata packets without a checksum option.
    """

    def __init__(
        self,
        *,
        demo: bool = True,
        config_ids: tuple[str, str, str] | None = None,
        ack_timeout_us: int = 500_000,
        config_retries: int = 5,
        keepalive_us: int = 40_000,
        comwdg_interval_us: int = 50_000,
        navdata_timeout_us: int = 1_000_000,
        wakeup_interval_us: int = 500_000,
        require_checksum: bool = True,
    ) -> None:
        if config_ids is not None:
            ConfigIds(0, *config_ids)  # validate early
        self._demo = demo
        self._config_ids = config_ids
        self._ack_timeout_us = ack_timeout_us
        self._config_retries = max(1, config_retries)
        self._keepalive_us = keepalive_us
        self._comwdg_interval_us = comwdg_interval_us
        self._navdata_timeout_us = navdata_timeout_us
        self._wakeup_interval_us = wakeup_interval_us
        self._require_checksum = require_checksum

        self._state = ClientState.IDLE
        self._seq = SequenceCounter()
        self._events: deque[ClientEvent] = deque()
        self._pending: list[bytes] = []

        self._last_navdata: Navdata | None = None
        self._last_nav_seq: int | None = None
        self._last_nav_us: int | None = None
        self._timeout_reported = False
        self._last_wakeup_us: int | None = None

        self._ack: bool | None = None
        self._watchdog_seen = False
        self._comwdg_wanted = False
        self._last_comwdg_us: int | None = None
        self._last_tx_us: int | None = None

        self._configs: deque[_PendingConfig] = deque()
        self._phase = _CfgPhase.IDLE
        self._phase_t = 0
        self._tries = 0
        self._bootstrap_acked = False

        self.navdata_received = 0
        """Count of navdata packets accepted."""
        self.navdata_dropped = 0
        """Count of valid navdata packets dropped as out of order."""
        self.malformed = 0
        """Count of navdata packets that failed to decode."""

    # ---- properties

    @property
    def state(self) -> ClientState:
        """Bootstrap progress."""
        return self._state

    @property
    def ready(self) -> bool:
        """True once :class:`BootstrapComplete` has been emitted."""
        return self._state is ClientState.READY

    @property
    def demo(self) -> bool:
        """True if demo navdata was requested."""
        return self._demo

    @property
    def mode(self) -> NavdataMode | None:
        """The drone's navdata mode per the last accepted packet (None before any)."""
        return None if self._last_navdata is None else _mode_of(self._last_navdata.state)

    @property
    def last_navdata(self) -> Navdata | None:
        """The last accepted navdata packet."""
        return self._last_navdata

    @property
    def last_seq(self) -> int:
        """The last AT sequence number used (0 before any command)."""
        return self._seq.last

    @property
    def configs_pending(self) -> int:
        """CONFIGs queued or in flight."""
        return len(self._configs)

    # ---- navdata port

    def wakeup(self, now_us: int) -> bytes:
        """The payload to send to the drone's navdata port (5554) to start or revive navdata."""
        self._last_wakeup_us = now_us
        return NAVDATA_REQUEST

    def wakeup_due(self, now_us: int) -> bool:
        """True if a :meth:`wakeup` should be sent now: never sent, or no navdata received for
        ``wakeup_interval_us`` since both the last packet and the last wake-up."""
        if self._last_wakeup_us is None:
            return True
        last = self._last_wakeup_us
        if self._last_nav_us is not None:
            last = max(last, self._last_nav_us)
        return now_us - last >= self._wakeup_interval_us

    def receive_navdata(self, data: bytes, now_us: int) -> None:
        """Feed one UDP payload received on the navdata port. Never raises on bad bytes."""
        try:
            nav = decode_navdata(data, require_checksum=self._require_checksum)
        except NavdataError as exc:
            self.malformed += 1
            self._events.append(Malformed(str(exc), _snippet(data)))
            return
        state = nav.state
        timed_out = (
            self._last_nav_us is not None and now_us - self._last_nav_us >= self._navdata_timeout_us
        )
        resync = nav.bootstrap or DroneState.COM_WATCHDOG in state or timed_out
        if self._last_nav_seq is not None and nav.sequence <= self._last_nav_seq and not resync:
            self.navdata_dropped += 1
            return
        self._last_nav_seq = nav.sequence
        self._last_nav_us = now_us
        self._timeout_reported = False
        self._last_navdata = nav
        self.navdata_received += 1
        self._events.append(NavdataReceived(nav, now_us))

        watchdog = DroneState.COM_WATCHDOG in state and not nav.bootstrap
        if watchdog and not self._watchdog_seen:
            self._events.append(WatchdogSet(now_us))
        self._watchdog_seen = watchdog
        if watchdog:
            self._comwdg_wanted = True

        self._ack = DroneState.COMMAND in state
        if self._state is ClientState.IDLE or (self._state is ClientState.READY and nav.bootstrap):
            # first packet, or the drone rebooted into bootstrap: (re)send the mode CONFIG
            self._state = ClientState.BOOTSTRAPPING
            self._bootstrap_acked = False
            value = "TRUE" if self._demo else "FALSE"
            cfg = _PendingConfig("general:navdata_demo", value, True)
            if self._phase is _CfgPhase.IDLE:
                self._configs.appendleft(cfg)
            else:  # keep the CONFIG in flight at the head of the queue
                self._configs.insert(1, cfg)
        self._advance_config(now_us)

        if (
            self._state is ClientState.BOOTSTRAPPING
            and self._bootstrap_acked
            and _mode_of(state) is (NavdataMode.DEMO if self._demo else NavdataMode.FULL)
        ):
            self._state = ClientState.READY
            self._events.append(BootstrapComplete(self._demo, now_us))

    def next_event(self) -> ClientEvent | None:
        """The oldest event not yet returned, or None."""
        return self._events.popleft() if self._events else None

    # ---- AT port

    def send(self, cmd: AtCommand, now_us: int) -> list[bytes]:
        """Queue ``cmd`` and return the datagrams to send to the AT port now.

        ``cmd.seq`` is ignored: the session numbers every command. A :class:`Config` goes
        through the acknowledged handshake (:meth:`set_config`). Raises :class:`ValueError`
        for a PCMD with values outside [-1, 1] (a local error: the caller must clamp).
        """
        if isinstance(cmd, Config):
            return self.set_config(cmd.key, cmd.value, now_us)
        if isinstance(cmd, Pcmd) and not cmd.in_range():
            raise ValueError(f"PCMD values must be within [-1, 1]: {cmd}")
        self._enqueue(cmd)
        return self._flush(now_us)

    def send_all(self, cmds: Iterable[AtCommand], now_us: int) -> list[bytes]:
        """Like :meth:`send` for several commands, packed into as few datagrams as possible."""
        for cmd in cmds:
            if isinstance(cmd, Config):
                self._queue_config(cmd.key, cmd.value, now_us)
            elif isinstance(cmd, Pcmd) and not cmd.in_range():
                raise ValueError(f"PCMD values must be within [-1, 1]: {cmd}")
            else:
                self._enqueue(cmd)
        return self._flush(now_us)

    def set_config(self, key: str, value: str, now_us: int) -> list[bytes]:
        """Queue ``AT*CONFIG key=value`` for the acknowledged handshake; :class:`ConfigAck` or
        :class:`ConfigTimeout` follows. Returns datagrams to send now (possibly none)."""
        self._queue_config(key, value, now_us)
        return self._flush(now_us)

    def tick(self, now_us: int) -> list[bytes]:
        """Advance timers: navdata timeout, CONFIG retries, COMWDG answers and keep-alives.

        Returns the datagrams to send to the AT port now. Call it at least every
        ``keepalive_us`` (every control-loop iteration is fine).
        """
        if (
            self._last_nav_us is not None
            and not self._timeout_reported
            and now_us - self._last_nav_us >= self._navdata_timeout_us
        ):
            self._timeout_reported = True
            self._last_nav_seq = None
            self._watchdog_seen = False
            self._events.append(NavdataTimeout(now_us - self._last_nav_us))
        self._config_timeouts(now_us)
        if self._comwdg_wanted and (
            self._last_comwdg_us is None
            or now_us - self._last_comwdg_us >= self._comwdg_interval_us
        ):
            self._comwdg_wanted = False
            self._last_comwdg_us = now_us
            self._enqueue(Comwdg(0))
        if (
            not self._pending
            and self._last_tx_us is not None
            and now_us - self._last_tx_us >= self._keepalive_us
        ):
            self._enqueue(Comwdg(0))
        return self._flush(now_us)

    # ---- internals

    def _enqueue(self, cmd: AtCommand) -> None:
        self._pending.append(replace(cmd, seq=self._seq.next()).encode())

    def _enqueue_config(self, cfg: _PendingConfig) -> None:
        chunk = b""
        if self._config_ids is not None:
            chunk = ConfigIds(self._seq.next(), *self._config_ids).encode()
        self._pending.append(chunk + Config(self._seq.next(), cfg.key, cfg.value).encode())

    def _flush(self, now_us: int) -> list[bytes]:
        if not self._pending:
            return []
        out = _pack_chunks(self._pending, MAX_DATAGRAM)
        self._pending.clear()
        self._last_tx_us = now_us
        return out

    def _queue_config(self, key: str, value: str, now_us: int) -> None:
        Config(0, key, value)  # validate now, not when it is finally sent
        self._configs.append(_PendingConfig(key, value))
        self._advance_config(now_us)

    def _set_phase(self, phase: _CfgPhase, now_us: int) -> None:
        self._phase = phase
        self._phase_t = now_us
        self._tries = 1

    def _advance_config(self, now_us: int) -> None:
        """Run the CONFIG handshake as far as the last known state bit 6 allows."""
        while True:
            if self._phase is _CfgPhase.IDLE:
                if not self._configs or self._ack is None:
                    return
                if self._ack:
                    self._enqueue(Ctrl(0, CtrlMode.ACK))
                    self._set_phase(_CfgPhase.PRE_CLEAR, now_us)
                else:
                    self._enqueue_config(self._configs[0])
                    self._set_phase(_CfgPhase.WAIT_ACK, now_us)
                return
            if self._phase is _CfgPhase.PRE_CLEAR:
                if self._ack:
                    return
                self._phase = _CfgPhase.IDLE
                continue
            if self._phase is _CfgPhase.WAIT_ACK:
                if not self._ack:
                    return
                cfg = self._configs[0]
                self._events.append(ConfigAck(cfg.key, cfg.value))
                if cfg.bootstrap:
                    self._bootstrap_acked = True
                self._enqueue(Ctrl(0, CtrlMode.ACK))
                self._set_phase(_CfgPhase.WAIT_CLEAR, now_us)
                return
            # WAIT_CLEAR
            if self._ack:
                return
            self._configs.popleft()
            self._phase = _CfgPhase.IDLE

    def _config_timeouts(self, now_us: int) -> None:
        if self._phase is _CfgPhase.IDLE or now_us - self._phase_t < self._ack_timeout_us:
            return
        retry = self._tries < self._config_retries
        if self._phase is _CfgPhase.WAIT_ACK:
            cfg = self._configs[0]
            if retry or cfg.bootstrap:
                self._enqueue_config(cfg)
                self._phase_t, self._tries = now_us, self._tries + 1
            else:
                self._configs.popleft()
                self._phase = _CfgPhase.IDLE
                self._events.append(ConfigTimeout(cfg.key, cfg.value))
                self._advance_config(now_us)
        elif retry:
            self._enqueue(Ctrl(0, CtrlMode.ACK))
            self._phase_t, self._tries = now_us, self._tries + 1
        elif self._phase is _CfgPhase.WAIT_CLEAR:
            # acked already; bit 6 seems stuck: move on to the next CONFIG regardless
            self._configs.popleft()
            self._phase = _CfgPhase.IDLE
        else:
            # PRE_CLEAR and bit 6 stuck: send the CONFIG anyway; its ACK is then ambiguous
            self._enqueue_config(self._configs[0])
            self._set_phase(_CfgPhase.WAIT_ACK, now_us)


# --------------------------------------------------------------------------------------------
# Drone


class DroneSession:
    """The emulated-drone side of the link, for the SITL (the server owns the sockets).

    Typical use by a server::

        s = DroneSession()
        on navdata-port packet (data, addr): s.receive_wakeup(data, now); remember addr
        on AT-port packet data:             s.receive_at(data, now)
        while (ev := s.next_event()) is not None: firmware.handle(ev)
        every s.navdata_period_us:          send s.navdata(firmware.demo(), now, state=...)

    Parameters (times in microseconds)
    ----------------------------------
    com_watchdog_s:
        Initial ``general:com_watchdog``: seconds of lost link before :class:`ComLostLanding`.
    watchdog_bit_us:
        AT silence that sets state bit 30 (dev guide: more than 50 ms).
    com_lost_us:
        AT silence that means the link is lost (dev guide: 2 s).
    """

    def __init__(
        self,
        *,
        com_watchdog_s: float = COM_INPUT_LANDING_TIME_S,
        watchdog_bit_us: int = COM_WATCHDOG_BIT_US,
        com_lost_us: int = COM_LOST_US,
    ) -> None:
        self._watchdog_bit_us = watchdog_bit_us
        self._com_lost_us = com_lost_us
        self._com_watchdog_us = round(com_watchdog_s * 1_000_000)
        self._events: deque[DroneEvent] = deque()
        self._seq = SequenceFilter()
        self._mode = NavdataMode.BOOTSTRAP
        self._ack = False
        self._watchdog_bit = True
        self._com_lost = False
        self._landing_sent = False
        self._last_rx_us: int | None = None
        self._requested = False
        self._nav_seq = 0
        self._ref_takeoff = False
        self._ref_emergency = False
        self._last_ref: Ref | None = None
        self._last_move: Move | None = None
        self._config: dict[str, str] = {}
        self._navdata_options = DEFAULT_NAVDATA_OPTIONS

        self.commands_accepted = 0
        """Count of AT commands executed."""
        self.commands_rejected = 0
        """Count of AT commands dropped for a stale seq."""
        self.malformed = 0
        """Count of malformed commands (or oversized datagrams)."""

    # ---- properties

    @property
    def mode(self) -> NavdataMode:
        """What :meth:`navdata` will send."""
        return self._mode

    @property
    def streaming(self) -> bool:
        """True once a navdata request arrived."""
        return self._requested

    @property
    def navdata_period_us(self) -> int:
        """How often the server should call :meth:`navdata`: 15 Hz, or 200 Hz in full mode."""
        return FULL_PERIOD_US if self._mode is NavdataMode.FULL else DEMO_PERIOD_US

    @property
    def ack(self) -> bool:
        """State bit 6: a CONFIG was processed and not yet acknowledged with CTRL 5."""
        return self._ack

    @property
    def com_watchdog(self) -> bool:
        """State bit 30 as of the last update."""
        return self._watchdog_bit

    @property
    def com_lost(self) -> bool:
        """State bit 13 (link lost) as of the last update."""
        return self._com_lost

    @property
    def takeoff_requested(self) -> bool:
        """The latched REF bit 9."""
        return self._ref_takeoff

    @property
    def last_ref(self) -> Ref | None:
        """The last accepted REF."""
        return self._last_ref

    @property
    def last_move(self) -> Move | None:
        """The last accepted PCMD / PCMD_MAG, interpreted."""
        return self._last_move

    @property
    def config(self) -> Mapping[str, str]:
        """Every configuration key set by AT*CONFIG so far (read-only view)."""
        return MappingProxyType(self._config)

    @property
    def com_watchdog_us(self) -> int:
        """Current ``general:com_watchdog`` in microseconds."""
        return self._com_watchdog_us

    @property
    def navdata_sequence(self) -> int:
        """Sequence number of the last navdata packet built (0 before the first)."""
        return self._nav_seq

    # ---- input

    def receive_wakeup(self, data: bytes, now_us: int) -> None:
        """Feed a packet received on the navdata port: any payload requests navdata."""
        self.tick(now_us)
        self._requested = True
        self._events.append(NavdataRequested(_snippet(data)))

    def receive_at(self, data: bytes, now_us: int) -> None:
        """Feed one UDP payload received on the AT port. Never raises on bad bytes.

        Malformed commands yield :class:`Malformed` and are skipped; the well-formed ones in
        the same datagram still run. A datagram over 1024 bytes is rejected whole.
        """
        self.tick(now_us)
        if len(data) > MAX_DATAGRAM:
            self.malformed += 1
            self._events.append(
                Malformed(f"datagram of {len(data)} bytes exceeds {MAX_DATAGRAM}", _snippet(data))
            )
            return
        pieces = split_datagram(data)
        if not pieces:
            self.malformed += 1
            self._events.append(Malformed("datagram holds no command", _snippet(data)))
            return
        parsed: list[AtCommand | Malformed] = []
        for piece in pieces:
            try:
                parsed.append(parse_command(piece))
            except AtParseError as exc:
                parsed.append(Malformed(str(exc), _snippet(piece)))
        if any(not isinstance(item, Malformed) for item in parsed):
            if self._com_lost and self._last_rx_us is not None:
                self._events.append(ComRestored(now_us - self._last_rx_us))
            self._com_lost = False
            self._landing_sent = False
            self._last_rx_us = now_us
        for item in parsed:
            if isinstance(item, Malformed):
                self.malformed += 1
                self._events.append(item)
            elif not self._seq.accept(item.seq):
                self.commands_rejected += 1
                self._events.append(SequenceRejected(item, self._seq.last))
            else:
                self.commands_accepted += 1
                self._dispatch(item)

    def tick(self, now_us: int) -> None:
        """Advance the watchdog timers to ``now_us`` (also done by every other call)."""
        if self._last_rx_us is None:
            return
        gap = now_us - self._last_rx_us
        if gap > self._watchdog_bit_us:
            self._watchdog_bit = True
        if gap >= self._com_lost_us and not self._com_lost:
            self._com_lost = True
            self._events.append(ComLost(gap))
        if (
            self._com_lost
            and not self._landing_sent
            and gap >= self._com_lost_us + self._com_watchdog_us
        ):
            self._landing_sent = True
            self._events.append(ComLostLanding(gap))

    def next_event(self) -> DroneEvent | None:
        """The oldest event not yet returned, or None."""
        return self._events.popleft() if self._events else None

    # ---- output

    def navdata(
        self,
        demo: NavdataDemo,
        now_us: int,
        *,
        state: DroneState | int = HEALTHY_STATE,
        options: Iterable[NavdataOption] = (),
        vision_flag: int = 0,
    ) -> bytes:
        """Build the next navdata packet for the current mode.

        ``state`` carries the firmware's bits (FLY, EMERGENCY, VBAT_LOW...); the session
        overrides the bits it owns: 6 (ACK), 10 (demo), 11 (bootstrap), 13 (com lost) and 30
        (com watchdog). Bootstrap mode sends no options; demo mode sends ``demo``, TIME if
        ``general:navdata_options`` asks for it, and those of ``options`` whose tag is in that
        mask; full mode sends ``demo``, TIME and all ``options``. Raises :class:`ValueError`
        for tag 27, or for DEMO/TIME/checksum among ``options``.
        """
        self.tick(now_us)
        extra = list(options)
        for opt in extra:
            if opt.tag in (OptionTag.ZIMMU_3000_OR_GPS, OptionTag.DEMO, OptionTag.TIME):
                raise ValueError(f"option tag {opt.tag} cannot be passed in options")
        bits = DroneState(int(state)) & ~_SESSION_BITS
        if self._ack:
            bits |= DroneState.COMMAND
        if self._watchdog_bit:
            bits |= DroneState.COM_WATCHDOG
        if self._com_lost:
            bits |= DroneState.COM_LOST
        opts: list[NavdataOption]
        if self._mode is NavdataMode.BOOTSTRAP:
            bits |= DroneState.NAVDATA_BOOTSTRAP
            opts = []
        elif self._mode is NavdataMode.DEMO:
            bits |= DroneState.NAVDATA_DEMO
            mask = self._navdata_options
            opts = [demo]
            if mask & (1 << OptionTag.TIME):
                opts.append(Time.from_us(now_us))
            opts += [o for o in extra if o.tag < 32 and mask & (1 << o.tag)]
        else:
            opts = [demo, Time.from_us(now_us), *extra]
        self._nav_seq += 1
        return encode_navdata(bits, self._nav_seq, opts, vision_flag=vision_flag)

    # ---- internals

    def _dispatch(self, cmd: AtCommand) -> None:
        ev = self._events
        if isinstance(cmd, Ref):
            if cmd.emergency and not self._ref_emergency:
                ev.append(Emergency())
            self._ref_emergency = cmd.emergency
            if cmd.takeoff != self._ref_takeoff:
                ev.append(Takeoff() if cmd.takeoff else Land())
            self._ref_takeoff = cmd.takeoff
            self._last_ref = cmd
        elif isinstance(cmd, Pcmd):
            move = Move.from_command(cmd)
            self._last_move = move
            ev.append(move)
        elif isinstance(cmd, Ftrim):
            ev.append(FlatTrim())
        elif isinstance(cmd, Calib):
            ev.append(Calibrate(cmd.device))
        elif isinstance(cmd, Config):
            self._apply_config(cmd.key, cmd.value)
            self._ack = True
            ev.append(ConfigSet(cmd.key, cmd.value))
        elif isinstance(cmd, Ctrl):
            if cmd.mode == CtrlMode.ACK:
                self._ack = False
                ev.append(CtrlAck())
            elif cmd.mode in (CtrlMode.CFG_GET, CtrlMode.CUSTOM_CFG_GET):
                ev.append(ConfigRequested(cmd.mode))
            else:
                ev.append(CommandReceived(cmd))
        elif isinstance(cmd, Comwdg):
            self._watchdog_bit = False
            ev.append(WatchdogReset())
        else:
            ev.append(CommandReceived(cmd))

    def _apply_config(self, key: str, value: str) -> None:
        self._config[key] = value
        k = key.strip().lower()
        v = value.strip()
        if k == "general:navdata_demo":
            self._mode = NavdataMode.DEMO if v.upper() == "TRUE" else NavdataMode.FULL
        elif k == "general:com_watchdog":
            seconds = _parse_number(v)
            if seconds is not None and seconds >= 0:
                self._com_watchdog_us = round(seconds * 1_000_000)
        elif k == "general:navdata_options":
            mask = _parse_number(v)
            if mask is not None and mask == int(mask) and 0 <= mask < 1 << 32:
                self._navdata_options = int(mask)


def _parse_number(text: str) -> float | None:
    try:
        x = float(int(text, 0)) if text.lower().startswith("0x") else float(text)
    except ValueError:
        return None
    return x if math.isfinite(x) else None
