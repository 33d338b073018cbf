"""The flightctl side of the AR.Drone link: :class:`ClientSession` (bootstrap, CONFIG handshake,
watchdog answers, confirmed AT*REF), sans-IO. How it works with the drone and where the sources
disagree: :mod:`.link`.

Cycles. A control loop hands each period's commands to :meth:`ClientSession.cycle`, which sends
them in one datagram together with everything the session owes the drone (a REF being confirmed,
COMWDG answers, CONFIG handshake steps and retries), numbered consecutively. The drone drops a
command whose sequence number is older than one it has executed, so commands of one cycle can
never be reordered against each other: a REF cannot be stranded behind the PCMD of its own cycle.
Between cycles :meth:`ClientSession.poll` advances the timers and holds what it owes for the next
cycle, sending it by itself only when no cycle came for ``hold_us``.

REF. :meth:`ClientSession.request_ref` makes the session send the take-off, land or emergency
REF in every cycle until navdata shows the state (:class:`RefConfirmed`) or ``ref_timeout_us``
passes (:class:`RefTimeout`), as the SDK's client does. The emergency bit is a toggle on its rising
edge: it is held up until navdata confirms and then held down for ``REARM_CYCLES`` cycles; a next toggle
asked for before those went out (an emergency at once after a reset) waits for them, so that it is a rising
edge again.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Literal

from .at import (
    MAX_DATAGRAM,
    AtCommand,
    Comwdg,
    Config,
    ConfigIds,
    Ctrl,
    CtrlMode,
    Pcmd,
    Ref,
    SequenceCounter,
    pack_chunks,
)
from .events import (
    BootstrapComplete,
    ClientEvent,
    ConfigAck,
    ConfigTimeout,
    Malformed,
    NavdataReceived,
    NavdataTimeout,
    RefConfirmed,
    RefTimeout,
    WatchdogSet,
)
from .link import NAVDATA_REQUEST, NavdataMode
from .navdata import CtrlState, DroneState, Navdata, NavdataError, decode_navdata

__all__ = ["REARM_CYCLES", "ClientSession", "ClientState", "RefGoal"]

RefGoal = Literal["takeoff", "land", "emergency", "reset"]
"""What a confirmed REF asks for: fly, land, cut the motors (emergency), leave the emergency."""

REARM_CYCLES = 3
"""After an emergency toggle (confirmed or timed out), a REF with bit 8 down goes out in this many
cycles, so that the next toggle is a rising edge even if some of them are lost."""

_LANDING_OR_LANDED = frozenset({CtrlState.TRANS_LANDING, CtrlState.LANDED, CtrlState.DEFAULT, CtrlState.INIT})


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


@dataclass(slots=True)
class _RefRequest:
    goal: RefGoal
    ref: Ref
    start_us: int
    cycles: int = 0
    last_us: int | None = None


def _ref_reached(goal: RefGoal, nav: Navdata) -> bool:
    """True if ``nav`` shows the state ``goal`` asks for."""
    state = nav.state
    emergency = DroneState.EMERGENCY in state
    if goal == "takeoff":
        return DroneState.FLY in state and not emergency
    if goal == "land":
        demo = nav.demo
        return DroneState.FLY not in state or (demo is not None and int(demo.major) in _LANDING_OR_LANDED)
    if goal == "emergency":
        return emergency
    return not emergency  # reset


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
    ref_timeout_us:
        How long a REF of :meth:`request_ref` is repeated at most without navdata confirming it.
    hold_us:
        :meth:`poll` sends what the session owes the drone by itself only when no datagram went
        out for this long (otherwise it rides with the next :meth:`cycle`). A REF being confirmed
        is repeated this often when no cycles come.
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
        ref_timeout_us: int = 5_000_000,
        hold_us: int = 25_000,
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
        self._ref_timeout_us = ref_timeout_us
        self._hold_us = hold_us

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

        self._ref: _RefRequest | None = None
        self._rearm = 0

        self.navdata_received = 0
        """Count of navdata packets accepted."""
        self.navdata_dropped = 0
        """Count of valid navdata packets dropped as out of order."""
        self.malformed = 0
        """Count of navdata packets that failed to decode."""
        self.config_retries = 0
        """Count of CONFIG handshake steps (CONFIG or CTRL ACK) sent again after a timeout."""
        self.ref_sent = 0
        """Count of REFs sent for :meth:`request_ref` (one per cycle while unconfirmed)."""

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
        return None if self._last_navdata is None else NavdataMode.of(self._last_navdata.state)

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

    @property
    def ref_pending(self) -> RefGoal | None:
        """The goal of the REF being repeated until navdata confirms it, or None."""
        return None if self._ref is None else self._ref.goal

    # ---- navdata port

    @property
    def last_wakeup_us(self) -> int | None:
        """When :meth:`wakeup` was last called [us] (None: never)."""
        return self._last_wakeup_us

    @property
    def last_navdata_us(self) -> int | None:
        """When the last valid, in-order navdata packet arrived [us] (None: none yet)."""
        return self._last_nav_us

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
            self._events.append(Malformed.of(str(exc), data))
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
        self._check_ref(nav, now_us)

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
            and NavdataMode.of(state) is (NavdataMode.DEMO if self._demo else NavdataMode.FULL)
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

    def request_ref(self, goal: RefGoal, now_us: int) -> bool:
        """Send the REF for ``goal`` in every cycle from now until navdata shows it (or the REF
        timeout); it replaces a REF still unconfirmed. Returns False, and sends nothing, for
        ``"emergency"`` while navdata shows emergency or ``"reset"`` while it does not (bit 8
        would toggle the wrong way).
        """
        nav = self._last_navdata
        in_emergency = nav is not None and DroneState.EMERGENCY in nav.state
        if (goal == "emergency" and in_emergency) or (goal == "reset" and not in_emergency):
            return False
        if goal in ("emergency", "reset"):
            ref = Ref(0, emergency=True)
        else:
            ref = Ref(0, takeoff=goal == "takeoff")
        # a REF with bit 8 down still owed after the last toggle (_rearm) stays owed: a new toggle goes out after
        # it, so that the drone sees its rising edge; take-off and land REFs hold bit 8 down themselves
        self._ref = _RefRequest(goal, ref, now_us)
        return True

    def cycle(self, cmds: Iterable[AtCommand], now_us: int) -> list[bytes]:
        """One control cycle: ``cmds`` (e.g. the period's PCMD) and everything the session owes
        the drone (REF until confirmed, COMWDG, CONFIG steps), numbered consecutively, in one
        datagram (more only past the 1024-byte limit). Raises :class:`ValueError` like
        :meth:`send` for a PCMD out of range, before anything is queued."""
        cmds = list(cmds)
        for cmd in cmds:
            if isinstance(cmd, Pcmd) and not cmd.in_range():
                raise ValueError(f"PCMD values must be within [-1, 1]: {cmd}")
        self._timers(now_us)
        self._enqueue_ref(now_us)
        for cmd in cmds:
            if isinstance(cmd, Config):
                self._queue_config(cmd.key, cmd.value, now_us)
            else:
                self._enqueue(cmd)
        if (
            not self._pending
            and self._last_tx_us is not None
            and now_us - self._last_tx_us >= self._keepalive_us
        ):
            self._enqueue(Comwdg(0))
        return self._flush(now_us)

    def poll(self, now_us: int) -> list[bytes]:
        """Advance timers between cycles. What the session owes the drone waits for the next
        :meth:`cycle`; it is returned here only when nothing went out for ``hold_us`` (no cycles:
        bootstrap, configuration, a caller that does not send)."""
        self._timers(now_us)
        if self._last_tx_us is not None and now_us - self._last_tx_us < self._hold_us:
            return []
        return self.cycle((), now_us)

    def tick(self, now_us: int) -> list[bytes]:
        """Advance timers: navdata timeout, CONFIG retries, COMWDG answers and keep-alives.

        Returns the datagrams to send to the AT port now (a :meth:`cycle` without commands).
        Call it at least every ``keepalive_us`` (every control-loop iteration is fine).
        """
        return self.cycle((), now_us)

    # ---- internals

    def _timers(self, now_us: int) -> None:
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
        r = self._ref
        if r is not None and now_us - r.start_us >= self._ref_timeout_us:
            self._ref = None
            self._events.append(RefTimeout(r.goal, r.cycles, now_us - r.start_us))
            if r.ref.emergency:
                self._rearm = REARM_CYCLES
        if self._comwdg_wanted and (
            self._last_comwdg_us is None
            or now_us - self._last_comwdg_us >= self._comwdg_interval_us
        ):
            self._comwdg_wanted = False
            self._last_comwdg_us = now_us
            self._enqueue(Comwdg(0))

    def _enqueue_ref(self, now_us: int) -> None:
        r = self._ref
        if r is not None and not (r.ref.emergency and self._rearm > 0):
            self._enqueue(r.ref)
            r.cycles += 1
            r.last_us = now_us
            self.ref_sent += 1
            if not r.ref.emergency:
                self._rearm = 0  # this REF holds bit 8 down
        elif self._rearm > 0:
            self._rearm -= 1
            self._enqueue(Ref(0))

    def _check_ref(self, nav: Navdata, now_us: int) -> None:
        r = self._ref
        if r is None or r.cycles == 0 or not _ref_reached(r.goal, nav):
            return
        self._ref = None
        self._events.append(RefConfirmed(r.goal, r.cycles, now_us - r.start_us))
        if r.ref.emergency:
            self._rearm = REARM_CYCLES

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
        out = pack_chunks(self._pending, MAX_DATAGRAM)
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
                self.config_retries += 1
            else:
                self._configs.popleft()
                self._phase = _CfgPhase.IDLE
                self._events.append(ConfigTimeout(cfg.key, cfg.value))
                self._advance_config(now_us)
        elif retry:
            self._enqueue(Ctrl(0, CtrlMode.ACK))
            self._phase_t, self._tries = now_us, self._tries + 1
            self.config_retries += 1
        elif self._phase is _CfgPhase.WAIT_CLEAR:
            # acked already; bit 6 seems stuck: move on to the next CONFIG regardless
            self._configs.popleft()
            self._phase = _CfgPhase.IDLE
        else:
            # PRE_CLEAR and bit 6 stuck: send the CONFIG anyway; its ACK is then ambiguous
            self._enqueue_config(self._configs[0])
            self._set_phase(_CfgPhase.WAIT_ACK, now_us)
