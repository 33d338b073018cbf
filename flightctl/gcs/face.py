"""The ground-station face: a sans-IO MAVLink 2 vehicle state machine (h11 style).

:class:`GcsFace` touches no socket and no clock. Datagrams come in through :meth:`GcsFace.receive`
with the time and the sender's address; :meth:`GcsFace.tick` takes the current :class:`Telemetry`,
handles what arrived since the last tick (so every command is judged against fresh telemetry and
ACKed in that same tick), and returns ``[(datagram, addr)]`` to send: replies go to the address
their request came from, streams and STATUSTEXT to ``addr=None`` ("the ground station": the
transport's default peer). What the ground station asked for is read with
:meth:`GcsFace.next_request` (typed :data:`GcsRequest` values, paper frame; ``flightctl.gcs.values``),
or judged as it is made by the runtime's ``decide``. The transport is ``flightctl.gcs.server.GcsServer``;
the runtime decides what a request does.

Identity: system 1, component 1 (MAV_COMP_ID_AUTOPILOT1), MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_GENERIC,
MAVLink 2. ``custom_mode`` in PX4's layout (``protocols.mavlink``), decoded by MAVSDK for generic
autopilots too. See ``docs/mavlink-vehicle.md`` for what MAVSDK, MAVProxy and QGC check.

What is answered to what (a message addressed to another system or component is ignored:
``gcs.inbound``); the details are in the module named on the right::

    COMMAND_LONG, COMMAND_INT      COMMAND_ACK to the sender, then the reply       gcs.commands
                                   asked for; requests (the table, retries)
    SET_MODE                       as DO_SET_MODE, without an ACK                  gcs.commands, .modes
    SET_POSITION_TARGET_LOCAL_NED  SetPosition, or dropped with a STATUSTEXT       gcs.modes
    PARAM_REQUEST_LIST, _READ      PARAM_VALUE (all REAL32)                        gcs.params
    PARAM_SET                      PARAM_VALUE echo; ParamSet, or a STATUSTEXT     gcs.params
    MISSION_* (upload, download,   the mission microservice; requests Mission-     gcs.mission_protocol
      clear, set current)          Uploaded, -Cleared, -SetCurrent, Fence-
                                   Uploaded, -Cleared
    TIMESYNC with tc1 = 0          TIMESYNC (tc1 = our time in ns, ts1 echoed)     here
    PING with target_system 0      PING to the sender                              here
    FILE_TRANSFER_PROTOCOL         a NAK at once (FTP is not advertised)           gcs.ftp
    SETUP_SIGNING                  the new key, or refused with a STATUSTEXT       gcs.link_signing
    HEARTBEAT (a ground station's) the GCS-loss timer; first contact: a warning    here, gcs.link_signing
                                   when signing is off
    anything else                  ignored

Sent unasked (``gcs.streams``): the streams (HEARTBEAT with the mode of ``gcs.modes``, SYS_STATUS, ...,
MISSION_CURRENT; rates set by SET_MESSAGE_INTERVAL) and STATUSTEXT (:meth:`GcsFace.statustext`; with
``announce_states`` every change of armed and flight state); MISSION_ITEM_REACHED then MISSION_CURRENT
(:meth:`GcsFace.mission_reached`), MISSION_CURRENT when a set-current was taken, PARAM_VALUE for a change
the runtime made (:meth:`GcsFace.update_param`), NAMED_VALUE_FLOAT (:meth:`GcsFace.named_value`).
MAVLink 2 signing, on and off, and the unsigned warning: ``gcs.link_signing``.

Link loss, on the caller's clock (simulated time in lockstep): :meth:`GcsFace.offboard_stale` (no
accepted SET_POSITION_TARGET_LOCAL_NED for COM_OF_LOSS_T seconds once the stream started) and
:meth:`GcsFace.gcs_lost` (no HEARTBEAT from ``gcs_sysid`` for COM_DL_LOSS_T seconds once one was
seen). The timeouts are read from the parameter table when it has those names, else the constructor
defaults. The face only reports; the runtime acts (hold, land) and may announce it with
:meth:`GcsFace.statustext`.

Never raising: a datagram that does not parse is counted; a handler that fails is counted and told
(rate-limited STATUSTEXT) and the other messages are still handled; telemetry a float32 cannot carry is
sent as NaN and a message that still cannot be packed is skipped, both counted (:attr:`GcsFace.counters`).

Every name the face's modules define for its users stays importable from here.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any

from flightctl.gcs.commands import AIRBORNE, FORCE_DISARM_MAGIC, RETRY_WINDOW_US, CommandContext, Retries, set_mode
from flightctl.gcs.ftp import ftp_nak
from flightctl.gcs.inbound import MISSION_MESSAGES, Inbound, To, addressed
from flightctl.gcs.link_signing import UNAUTHENTICATED_TEXT, LinkSigning
from flightctl.gcs.mission_protocol import (
    Limits,
    MissionCleared,
    MissionItem,
    MissionProtocol,
    MissionSetCurrent,
    MissionUploaded,
)
from flightctl.gcs.modes import LOITER, OFFBOARD, POSCTL, SETPOINT_SANITY_M, ModeState, parse_setpoint
from flightctl.gcs.params import ParamTable
from flightctl.gcs.streams import (
    CAPABILITIES,
    DEFAULT_RATES_HZ,
    SENSORS,
    Shown,
    StatusTexts,
    StreamSchedule,
    announcements,
    pack_into,
    representable,
)
from flightctl.gcs.values import (
    FLOAT32_MAX,
    Addr,
    Arm,
    Counters,
    GcsRequest,
    Kill,
    Land,
    ParamSet,
    ParamSpec,
    SetMode,
    SetPosition,
    Takeoff,
    Telemetry,
)
from flightctl.geofence import Geofence
from flightctl.messages import FlightState, Severity
from protocols.mavlink import MODE_NAMES, decode_custom_mode, mavlink2, new_codec, parse_datagram

m = mavlink2

SYSID = 1
COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
DEFAULT_GCS_SYSID = 255
MAX_STATUSTEXT = 200  # characters kept of one STATUSTEXT (4 chunks)


class GcsFace:
    """Sans-IO MAVLink vehicle face toward ground stations. See the module docstring.

    ``decide``: the runtime's judge of a request, called as it is made (within :meth:`tick`): "" = done,
    else why not (a command is then ACKed DENIED; the runtime tells the pilot why). None: requests are
    queued for :meth:`next_request` and the commands ACKed on the face's own checks.
    """

    def __init__(
        self,
        params: Mapping[str, ParamSpec] | None = None,
        *,
        sysid: int = SYSID,
        compid: int = COMPID,
        gcs_sysid: int | Iterable[int] = (DEFAULT_GCS_SYSID, 245),
        takeoff_min: float = 0.2, takeoff_max: float = 3.0,
        max_altitude: float = 3.0, geofence_radius: float = 100.0,
        com_of_loss_t: float = 1.0, com_dl_loss_t: float = 10.0,
        announce_states: bool = True,
        version: tuple[int, int, int] = (0, 1, 0), uid: int = 0x464C_4354_4C00_0001,
        signing_clock: Callable[[], int] | None = None,
        mission_retry_s: float = 0.5, mission_retries: int = 5,
        decide: Callable[[GcsRequest], str] | None = None,
        geofence: Geofence | None = None,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.decide = decide
        self.accepted_messages = 0
        # heartbeats from any of these system ids feed COM_DL_LOSS_T (QGC/MAVProxy 255, MAVSDK 245)
        self.gcs_sysids = frozenset((gcs_sysid,) if isinstance(gcs_sysid, int) else gcs_sysid)
        self.takeoff_min = takeoff_min
        self.takeoff_max = takeoff_max
        self.max_altitude = max_altitude
        self.geofence_radius = geofence_radius
        self.announce_states = announce_states
        self.version = version
        self.uid = uid
        self._default_of_loss_t = com_of_loss_t
        self._default_dl_loss_t = com_dl_loss_t
        self._params = ParamTable(params)

        self._tx = new_codec(sysid, compid)
        self._rx = new_codec(sysid, compid)
        self._inbound: deque[Inbound] = deque(maxlen=1024)
        self._requests: deque[GcsRequest] = deque()
        self._out: list[tuple[Any, Addr]] = []  # a MAVLink message or a message id to render
        self._current_taken = False  # a set-current was taken this tick: MISSION_CURRENT answers it
        self._texts = StatusTexts(maxlen=64, max_chars=MAX_STATUSTEXT)
        self._retries = Retries()
        self._schedule = StreamSchedule()
        self._boot_us: int | None = None
        self._tel: Telemetry | None = None
        self._shown_state: tuple[FlightState, bool] | None = None
        self._modes = ModeState()
        self._gcs_last_us: int | None = None
        self._gcs_addr: Addr = None
        self._signing = LinkSigning(self._tx, self._rx, signing_clock)
        self._contact = False  # a foreign system has spoken (the unsigned warning goes out once then)
        self.counters = Counters()
        self.mission = MissionProtocol(self._tx, self.statustext, retry_s=mission_retry_s, retries=mission_retries,
                                       limits=Limits(3.0, takeoff_min, max_altitude), fence=geofence,
                                       decide=decide)

    # --------------------------------------------------------------------------------- signing

    def enable_signing(self, key: bytes, link_id: int = 0, state: Any = None,
                       timestamp_fn: Callable[[], int] | None = None) -> None:
        """MAVLink 2 signing: sign everything sent, reject unsigned/badly signed input (counted).

        ``state``: a ``protocols.mavlink_signing.SigningState`` saved by the last run (timestamps start
        above it, its streams reject replays); ``timestamp_fn``: the signing clock (default: the face's
        ``signing_clock``). See ``flightctl.gcs.link_signing``.
        """
        self._signing.enable(key, link_id, state, timestamp_fn)

    @property
    def signing(self) -> bool:
        """True when MAVLink signing is on."""
        return self._signing.on

    @property
    def unauthenticated(self) -> bool:
        """True when signing is off: anyone who can reach the socket may command the vehicle."""
        return not self._signing.on

    def signing_rejected(self) -> int:
        return self._signing.rejected()

    def signing_state(self) -> Any:
        """The ``SigningState`` to persist (highest timestamp sent/accepted, per-stream timestamps)."""
        return self._signing.state()

    def take_new_key(self) -> bytes | None:
        """A key installed by an accepted SETUP_SIGNING since the last call (to persist), or None."""
        return self._signing.take_new_key()

    # --------------------------------------------------------------------------------- in and out

    def receive(self, data: bytes, now_us: int, addr: Addr = None) -> None:
        """Take one datagram from ``addr``. Handling happens in the next :meth:`tick`; never raises."""
        self._boot(now_us)
        self.counters.rx_datagrams += 1
        msgs, bad = parse_datagram(self._rx, bytes(data))
        self.counters.rx_bad += bad
        for msg in msgs:
            self.counters.rx_messages += 1
            if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
                continue  # our own echo
            if not self.signing or msg.get_signed():
                self.accepted_messages += 1  # what may move a udpin server's stream to its sender
            if isinstance(msg, m.MAVLink_heartbeat_message):
                # bookkeeping at arrival time: loss timers must not depend on tick timing
                if msg.get_srcSystem() in self.gcs_sysids and msg.type == m.MAV_TYPE_GCS:
                    self._gcs_last_us = now_us
                    self._gcs_addr = addr
                    if not self._contact:  # first contact with a ground station
                        self._contact = True
                        if not self._signing.on:
                            self.statustext(Severity.WARNING, UNAUTHENTICATED_TEXT)
                continue
            self._inbound.append(Inbound(msg, addr, now_us))

    def _request(self, req: GcsRequest) -> str:
        """Hand ``req`` to the runtime: decided now (``decide``) or queued; "" or why it was refused."""
        if self.decide is None:
            self._requests.append(req)
            return ""
        return self.decide(req)

    def next_request(self) -> GcsRequest | None:
        """The next thing the ground station asked for, or None."""
        return self._requests.popleft() if self._requests else None

    def named_value(self, name: str, value: float, now_us: int) -> None:
        """Queue a NAMED_VALUE_FLOAT (``name`` at most 10 characters) for every ground station (sent at
        the next tick): telemetry without a message of its own, e.g. the position source's health."""
        self._out.append((self._tx.named_value_float_encode(now_us // 1000 & 0xFFFFFFFF,
                                                            name.encode("ascii")[:10], float(value)), None))

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for every ground station (sent at the next tick, chunked past 50 chars)."""
        if not self._texts.put(severity, text):
            self.counters.statustext_dropped += 1

    def tick(self, now_us: int, telemetry: Telemetry | None = None) -> list[tuple[bytes, Addr]]:
        """Handle what arrived, then emit replies, STATUSTEXT and due streams: ``[(datagram, addr)]``.

        ``addr`` None means the ground station (the transport's default peer).
        """
        self._boot(now_us)
        if telemetry is not None:
            self._tel = telemetry
        tel = self._tel if self._tel is not None else Telemetry(t_us=now_us)
        tel, bad = representable(tel)  # a diverging estimate must not stop the face (nor the loop)
        if bad:
            self.counters.unrepresentable += bad
            self._warn_limited("unrepresentable", "Telemetry out of range: sent as unknown (NaN)", now_us)
        self._announce(tel)
        if self._modes.offboard_selected and self.offboard_stale(now_us):
            self._modes.offboard_selected = False
        while self._inbound:
            item = self._inbound.popleft()
            try:
                self._handle(item, tel)
            except Exception as exc:  # one bad message must not stop the face
                self._bump(f"handler_error:{type(item.msg).__name__}")
                self._warn_limited("handler", f"gcs: error handling {item.msg.get_type()}: {exc}", now_us)
        if self._current_taken:
            # after the command's ACK, and with the item set: this tick's telemetry was taken before it was
            self._current_taken = False
            tel = replace(tel, mission_seq=self.mission.current)
            self._out.append((m.MAVLINK_MSG_ID_MISSION_CURRENT, None))
        self._out.extend(self.mission.tick(now_us))
        out = self._emit(tel, now_us)
        self.counters.tx_messages += len(out)
        return out

    def _emit(self, tel: Telemetry, now_us: int) -> list[tuple[bytes, Addr]]:
        """Pack what is queued, then the STATUSTEXTs, then the streams due."""
        shown = Shown(now_us, self._time_boot_ms(now_us), self.current_mode(tel, now_us), self.version, self.uid,
                      len(self.mission.items), self.mission.current)
        out: list[tuple[bytes, Addr]] = []
        errors = pack_into(out, self._tx, self._out, tel, shown)
        self._out.clear()
        errors += pack_into(out, self._tx, self._texts.drain(self._tx), tel, shown)
        errors += pack_into(out, self._tx, self._schedule.due(now_us), tel, shown)
        self.counters.render_errors += errors
        return out

    # --------------------------------------------------------------------------------- missions

    def load_mission(self, items: tuple[MissionItem, ...], home: tuple[float, float, float]) -> None:
        """Offer the runtime's own mission (``--mission``) for download, as if it had been uploaded."""
        self.mission.load(items, home)

    def mission_reached(self, seq: int) -> None:
        """The vehicle arrived at item ``seq``: MISSION_ITEM_REACHED, then MISSION_CURRENT, to everyone."""
        self._out.append((self._tx.mission_item_reached_encode(seq), None))
        self._out.append((m.MAVLINK_MSG_ID_MISSION_CURRENT, None))

    # --------------------------------------------------------------------------------- modes, link loss

    def current_mode(self, tel: Telemetry, now_us: int) -> tuple[int, int]:
        """The PX4 (main, sub) the HEARTBEAT shows for ``tel`` (see ``flightctl.gcs.modes``)."""
        return self._modes.shown(tel, now_us, self.com_of_loss_t)

    @property
    def com_of_loss_t(self) -> float:
        return self._params.value_or("COM_OF_LOSS_T", self._default_of_loss_t)

    @property
    def com_dl_loss_t(self) -> float:
        return self._params.value_or("COM_DL_LOSS_T", self._default_dl_loss_t)

    def offboard_stale(self, now_us: int) -> bool:
        """True when a setpoint stream started and nothing arrived for COM_OF_LOSS_T seconds."""
        return self._modes.stale(now_us, self.com_of_loss_t)

    def offboard_active(self, now_us: int) -> bool:
        """True when the setpoint stream started and is fresh."""
        return self._modes.active(now_us, self.com_of_loss_t)

    def reset_offboard(self) -> None:
        """Forget the setpoint stream (e.g. after the runtime landed on a stale stream)."""
        self._modes.sp_last_us = None
        self._modes.offboard_selected = False

    def gcs_lost(self, now_us: int) -> bool:
        """True when a HEARTBEAT from ``gcs_sysid`` was seen once and none for COM_DL_LOSS_T seconds."""
        return self._gcs_last_us is not None and now_us - self._gcs_last_us > self.com_dl_loss_t * 1e6

    @property
    def gcs_seen(self) -> bool:
        return self._gcs_last_us is not None

    @property
    def offboard_selected(self) -> bool:
        return self._modes.offboard_selected

    # --------------------------------------------------------------------------------- parameters

    @property
    def params(self) -> dict[str, ParamSpec]:
        return self._params.as_dict()

    def param(self, name: str) -> float:
        return self._params[name].value

    def update_param(self, name: str, value: float) -> None:
        """The runtime changed a parameter itself: store it and announce PARAM_VALUE to the GCS."""
        self._params.store(name, float(value))
        self._out.append((self._params.value_msg(self._tx, name), None))

    # --------------------------------------------------------------------------------- internals

    def _boot(self, now_us: int) -> None:
        if self._boot_us is None:
            self._boot_us = now_us

    def _time_boot_ms(self, now_us: int) -> int:
        return ((now_us - (self._boot_us or 0)) // 1000) & 0xFFFFFFFF

    def _bump(self, key: str) -> None:
        self.counters.extra[key] = self.counters.extra.get(key, 0) + 1

    def _warn_limited(self, key: str, text: str, now_us: int, every_us: int = 5_000_000) -> None:
        if self._texts.due_warning(key, now_us, every_us):
            self.statustext(Severity.WARNING, text)

    def _announce(self, tel: Telemetry) -> None:
        if self.announce_states:
            for severity, text in announcements(self._shown_state, tel):
                self.statustext(severity, text)
        self._shown_state = (tel.flight_state, tel.armed)

    def _command_context(self, tel: Telemetry, now_us: int, frame: int | None, replies: list[Any]) -> CommandContext:
        """What a command may use, as the face stands now (see ``flightctl.gcs.commands``)."""
        return CommandContext(
            tel=tel, now_us=now_us, frame=frame, request=self._request, say=self.statustext,
            judged=self.decide is not None, modes=self._modes, of_loss_t=self.com_of_loss_t,
            schedule=self._schedule, mission=self.mission, mission_events=self._mission_events, tx=self._tx,
            takeoff_range=(self.takeoff_min, self.takeoff_max), replies=replies,
        )

    def _mission_events(self) -> None:
        for ev in self.mission.take_events():
            self._request(ev)
        if self.mission.current_set:  # a set-current taken (decided or queued): MISSION_CURRENT shows it (tick)
            self.mission.current_set = False
            self._current_taken = True

    # --------------------------------------------------------------------------------- dispatch

    def _handle(self, it: Inbound, tel: Telemetry) -> None:
        """Hand one message to its handler in :attr:`_inbound_handlers` (others are ignored)."""
        entry = self._inbound_handlers.get(type(it.msg))  # pymavlink message classes have no subclasses
        if entry is not None and addressed(it.msg, entry[0], self.sysid, self.compid):
            entry[1](self, it, tel)

    # inbound handlers: (the message with its sender and arrival time, telemetry) ----------------------

    def _on_command_long(self, it: Inbound, tel: Telemetry) -> None:
        msg = it.msg
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(it, msg.command, p, None, tel, msg.confirmation)

    def _on_command_int(self, it: Inbound, tel: Telemetry) -> None:
        msg = it.msg
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(it, msg.command, p, msg.frame, tel)

    def _command(self, it: Inbound, command: int, p: tuple[float, ...], frame: int | None, tel: Telemetry,
                 confirmation: int | None = None) -> None:
        """Execute a command (or recognise its retry) and queue its ACK, then its replies, to the sender."""
        self.counters.commands += 1
        src = it.src
        replies: list[Any] = []
        result, retry = self._retries.run(self._command_context(tel, it.now_us, frame, replies), command, p, src,
                                          confirmation)
        if retry:
            self.counters.retries += 1  # answered again, not executed twice
        elif result == m.MAV_RESULT_DENIED:
            self.counters.denied += 1
        elif result == m.MAV_RESULT_UNSUPPORTED:
            self.counters.unsupported += 1
        # the ACK goes before any reply the command asked for, the way PX4 answers
        self._out.append((self._tx.command_ack_encode(command, result, 0, 0, src[0], src[1]), it.addr))
        self._out.extend((what, it.addr) for what in replies)

    def _on_set_mode(self, it: Inbound, tel: Telemetry) -> None:
        if it.msg.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = decode_custom_mode(it.msg.custom_mode)
            set_mode(self._command_context(tel, it.now_us, None, []), main, sub)
        else:
            self._warn_limited("set_mode", "SET_MODE needs a custom mode", it.now_us)

    def _on_set_position_target(self, it: Inbound, tel: Telemetry) -> None:
        self.counters.setpoints += 1
        sp = parse_setpoint(it.msg, self.max_altitude, self.geofence_radius, fenced=self.mission.fence is not None)
        if not isinstance(sp, SetPosition):
            self.counters.setpoints_rejected += 1
            self._warn_limited(*sp, it.now_us)
            return
        self._modes.sp_last_us = it.now_us
        self._request(sp)

    def _on_param_request_list(self, it: Inbound, tel: Telemetry) -> None:
        for name in self._params:
            self._out.append((self._params.value_msg(self._tx, name), it.addr))

    def _on_param_request_read(self, it: Inbound, tel: Telemetry) -> None:
        reply, unknown = self._params.read(self._tx, it.msg.param_id, it.msg.param_index)
        if reply is not None:
            self._out.append((reply, it.addr))
        elif unknown:
            self._warn_unknown_param(it.msg.param_id, it.now_us)

    def _on_param_set(self, it: Inbound, tel: Telemetry) -> None:
        name = it.msg.param_id
        if name in self._params:
            echo = self._params.set(self._tx, name, float(it.msg.param_value), self._request, self.statustext)
            self._out.append((echo, it.addr))
        else:
            self._warn_unknown_param(name, it.now_us)

    def _warn_unknown_param(self, name: str, now_us: int) -> None:
        self._warn_limited("param:" + name, f"Unknown parameter {name}", now_us, every_us=1_000_000)

    def _on_mission(self, it: Inbound, tel: Telemetry) -> None:
        """Every mission message goes to :class:`MissionProtocol`; its events become requests."""
        flying = tel.flight_state is FlightState.MISSION and tel.armed
        self._out.extend(self.mission.receive(it.msg, it.now_us, it.src, it.addr, tel.home, flying_mission=flying))
        self._mission_events()

    def _on_timesync(self, it: Inbound, tel: Telemetry) -> None:
        if it.msg.tc1 == 0:
            self._out.append((self._tx.timesync_encode(it.now_us * 1000, it.msg.ts1), it.addr))

    def _on_ping(self, it: Inbound, tel: Telemetry) -> None:
        if it.msg.target_system == 0:  # a broadcast
            src = it.src
            self._out.append((self._tx.ping_encode(it.msg.time_usec, it.msg.seq, src[0], src[1]), it.addr))

    def _on_file_transfer(self, it: Inbound, tel: Telemetry) -> None:
        payload = ftp_nak(bytes(it.msg.payload))
        if payload is not None:
            src = it.src
            self._out.append((self._tx.file_transfer_protocol_encode(0, src[0], src[1], payload), it.addr))

    def _on_setup_signing(self, it: Inbound, tel: Telemetry) -> None:
        counter, severity, text = self._signing.setup(it.msg, tel.armed)
        self._bump(counter)
        self.statustext(severity, text)

    # message type -> (whom it must be addressed to, handler); HEARTBEAT is handled on arrival
    _inbound_handlers: dict[type, tuple[To, Callable[[GcsFace, Inbound, Telemetry], None]]] = {
        m.MAVLink_command_long_message: (To.COMPONENT, _on_command_long),
        m.MAVLink_command_int_message: (To.COMPONENT, _on_command_int),
        m.MAVLink_set_position_target_local_ned_message: (To.COMPONENT, _on_set_position_target),
        m.MAVLink_param_request_list_message: (To.COMPONENT, _on_param_request_list),
        m.MAVLink_param_request_read_message: (To.COMPONENT, _on_param_request_read),
        m.MAVLink_param_set_message: (To.COMPONENT, _on_param_set),
        m.MAVLink_set_mode_message: (To.SYSTEM, _on_set_mode),
        **dict.fromkeys(MISSION_MESSAGES, (To.COMPONENT, _on_mission)),
        m.MAVLink_timesync_message: (To.ANYONE, _on_timesync),
        m.MAVLink_ping_message: (To.ANYONE, _on_ping),  # answered when target_system is 0 (a broadcast)
        m.MAVLink_file_transfer_protocol_message: (To.COMPONENT, _on_file_transfer),
        m.MAVLink_setup_signing_message: (To.COMPONENT, _on_setup_signing),
    }


# every public name of the face's modules, importable from here as before the split
__all__ = [
    "COMPID", "DEFAULT_GCS_SYSID", "MAX_STATUSTEXT", "SYSID", "GcsFace",  # the face
    "FLOAT32_MAX", "Addr", "Arm", "GcsRequest", "Kill", "Land", "ParamSet", "ParamSpec", "SetMode",  # values
    "SetPosition", "Takeoff", "Telemetry",
    "AIRBORNE", "FORCE_DISARM_MAGIC", "RETRY_WINDOW_US", "LOITER", "OFFBOARD", "POSCTL",  # commands, modes
    "SETPOINT_SANITY_M", "CAPABILITIES", "DEFAULT_RATES_HZ", "SENSORS", "representable",  # modes, streams
    "UNAUTHENTICATED_TEXT",  # link_signing
    "MODE_NAMES", "MissionCleared", "MissionSetCurrent", "MissionUploaded", "Severity",  # for the runtime
]
