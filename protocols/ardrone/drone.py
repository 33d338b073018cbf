"""The emulated drone's side of the AR.Drone link: :class:`DroneSession` (navdata modes, CONFIG
acknowledgement, AT sequence filter, communication watchdogs), sans-IO, for the SITL. How it works
with the client and where the sources disagree: :mod:`.link`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import Final

from .at import (
    MAX_DATAGRAM,
    AtCommand,
    AtParseError,
    Calib,
    Comwdg,
    Config,
    Ctrl,
    CtrlMode,
    Ftrim,
    Pcmd,
    Ref,
    SequenceFilter,
    parse_command,
    split_datagram,
)
from .events import (
    Calibrate,
    ComLost,
    ComLostLanding,
    CommandReceived,
    ComRestored,
    ConfigRequested,
    ConfigSet,
    CtrlAck,
    DroneEvent,
    Emergency,
    FlatTrim,
    Land,
    Malformed,
    Move,
    NavdataRequested,
    SequenceRejected,
    Takeoff,
    WatchdogReset,
)
from .link import (
    COM_INPUT_LANDING_TIME_S,
    COM_LOST_US,
    COM_WATCHDOG_BIT_US,
    DEFAULT_NAVDATA_OPTIONS,
    DEMO_PERIOD_US,
    FULL_PERIOD_US,
    NavdataMode,
)
from .navdata import HEALTHY_STATE, DroneState, NavdataDemo, NavdataOption, OptionTag, Time, encode_navdata

__all__ = ["DroneSession"]

_SESSION_BITS: Final[DroneState] = (
    DroneState.COMMAND
    | DroneState.NAVDATA_DEMO
    | DroneState.NAVDATA_BOOTSTRAP
    | DroneState.COM_LOST
    | DroneState.COM_WATCHDOG
)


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
        self._events.append(NavdataRequested(bytes(data[:64])))

    def receive_at(self, data: bytes, now_us: int) -> None:
        """Feed one UDP payload received on the AT port. Never raises on bad bytes.

        Malformed commands yield :class:`Malformed` and are skipped; the well-formed ones in
        the same datagram still run. A datagram over 1024 bytes is rejected whole.
        """
        self.tick(now_us)
        if len(data) > MAX_DATAGRAM:
            self.malformed += 1
            self._events.append(
                Malformed.of(f"datagram of {len(data)} bytes exceeds {MAX_DATAGRAM}", data)
            )
            return
        pieces = split_datagram(data)
        if not pieces:
            self.malformed += 1
            self._events.append(Malformed.of("datagram holds no command", data))
            return
        parsed: list[AtCommand | Malformed] = []
        for piece in pieces:
            try:
                parsed.append(parse_command(piece))
            except AtParseError as exc:
                parsed.append(Malformed.of(str(exc), piece))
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

    def skip_navdata(self, count: int) -> None:
        """Count ``count`` packets as built and never sent (an emulator that fell behind its period):
        the sequence stays one number per period, the clock a client may time the drone by."""
        if count > 0:
            self._nav_seq += count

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
