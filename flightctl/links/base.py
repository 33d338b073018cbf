"""The one link abstraction: every vehicle link implements :class:`Transport`.

Modelled on python-can's ``BusABC``: the base class owns context-manager use, an idempotent
``close()``, the health counters and argument checks; a link implements a few ``_hooks``.
Links are chosen by URI scheme through the lazy registry in ``flightctl.links``.

The contract every link keeps (``tests/contract`` checks it against each registered scheme):

* a URI the link cannot use raises :class:`LinkError` naming the URI, from the constructor;
* ``read_state``, ``send`` and the flight actions on a link that is not open (never opened, or
  closed) raise :class:`LinkError`; ``open()`` twice is one open, ``close()`` twice (or on a link
  never opened) is fine, a closed link does not reopen; ``with link:`` opens and closes it;
* ``read_state(timeout)`` returns within about ``timeout`` when nothing arrives (a lockstep link
  waits for the answer to the step in flight up to its own timeout, then raises LinkError);
* ``send`` of a command with a non-finite value raises :class:`LinkError` and sends nothing
  (counted in ``health().detail["bad_commands"]``);
* ``health()`` is a copy: changing it changes nothing in the link;
* ``truth()`` is the simulated vehicle's noise-free state (:class:`~flightctl.messages.Truth`), None on
  a real vehicle; ``autonomous_takeoff`` says whether the vehicle climbs to its take-off height by
  itself after ``takeoff()`` (the AR.Drone's firmware, MAVLink, CAN) or the controller flies the climb
  (simulations);
* ``drain_events()`` returns the link's own events since the last call, oldest first, as
  ``(kind, detail)`` pairs (e.g. a flight action confirmed or timed out), and empties them; a link
  with nothing to report returns ``[]``. The loop turns them into flight events every step;
* ``emergency()`` is the kill: the vehicle's motors stop wherever it is (it falls) and its states report
  ``emergency`` until it is reset (or, on a link that latches it, restarted);
* ``flat_trim`` (read-only) is None on a link whose vehicle has no flat trim (the default), else whether
  the link told the vehicle, while it reported itself on the ground, that it lies level (the AR.Drone's
  ``AT*FTRIM``): False before, True after;
* ``vehicle_limits`` (read-only) is a :class:`~flightctl.messages.VehicleLimits`: the largest commands
  the vehicle follows, as far as the link knows them (the AR.Drone's configured ``euler_angle_max``,
  ``control_vz_max`` and ``control_yaw``; a MAVLink vehicle's climb and descent maxima), None for each
  one it does not know (the default: all None). ``fly`` narrows the controller's input bounds to them;
* ``link_lost`` (read-only) is the link's own verdict that the vehicle is not being heard (no navdata
  for the AR.Drone session's timeout, no HEARTBEAT for a MAVLink link's ``heartbeat_timeout``, a
  lockstep step never answered), from what the link already tracks as it reads and sends; False on a
  link that has no such verdict (the default), before ``open()`` and after ``close()``;
* ``video`` is the link's camera stream, a :class:`~flightctl.video.frames.VideoFeed` of
  :class:`~flightctl.video.frames.CameraFrame` values as the vehicle encoded them (never decoded by the
  link), while the link is open with its video on; None for a link without video (the default) or with
  it off. Its counters are ``health().video`` (None without one). The feed is closed when the link closes.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any, ClassVar, Literal
from urllib.parse import parse_qs, urlsplit

from flightctl.messages import Command, LinkHealth, Truth, VehicleLimits, VehicleState

if TYPE_CHECKING:  # a link without cameras (every sim) does not import the video stack (~70 ms at start-up)
    from flightctl.video.frames import VideoFeed

FlightAction = Literal["arm", "takeoff", "land", "emergency"]
"""The flight actions a link takes (``Transport.arm()`` ... ``emergency()``; the ``_action`` hook's names)."""


class LinkError(RuntimeError):
    """A link could not be opened or used (bad URI, socket error, closed link)."""


class Transport(ABC):
    """A vehicle link. Units and frames as in :mod:`flightctl.messages`."""

    scheme: ClassVar[str] = ""
    autonomous_takeoff: ClassVar[bool] = False
    """True: after ``takeoff()`` the vehicle climbs to its take-off height by itself; False: the
    controller flies the climb."""
    kill_confirm_s: float = 0.0
    """[s] how long a flight waits after ``emergency()`` for a vehicle state that shows the motors cut, reading
    the link (which goes on sending the kill) and commanding nothing: a link whose kill is sent until the
    vehicle confirms it (the AR.Drone's REF); 0: the link's kill needs no confirmation."""

    def __init__(self, uri: str, **options: Any) -> None:
        try:
            parts = urlsplit(uri)
            port = parts.port  # range-checked by urllib
        except ValueError as exc:
            raise LinkError(f"{uri!r}: bad URI: {exc}") from exc
        if parts.scheme != self.scheme:
            raise LinkError(f"{type(self).__name__} takes {self.scheme}:// URIs, got {uri!r}")
        self.uri = uri
        self.host = parts.hostname or ""
        self.port = port
        self.query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
        self.options = options
        self._health = LinkHealth(detail={"bad_commands": 0})
        self._open = False
        self._closed = False
        # optional tap on the raw bytes ("rx"/"tx", datagram), e.g. the MCAP logger's /link/raw
        self.raw_hook: Callable[[str, bytes], None] | None = None
        self._link_events: list[tuple[str, str]] = []
        self.video: VideoFeed | None = None
        """The camera stream (see the module docstring): None for a link without video (this default)."""

    # -- lifecycle ---------------------------------------------------------------------------------
    def open(self) -> None:
        if self._closed:
            raise LinkError(f"{self.uri}: link was closed; make a new one")
        if not self._open:
            self._open_link()
            self._open = True
            self._health.connected = True

    def close(self) -> None:
        """Idempotent: closing twice, or a link never opened, is fine."""
        if self._open and not self._closed:
            try:
                self._close_link()
            finally:
                self._health.connected = False
        self._open = False
        self._closed = True

    def __enter__(self) -> Transport:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._open

    # -- data --------------------------------------------------------------------------------------
    def read_state(self, timeout: float) -> VehicleState | None:
        """The newest vehicle state, waiting at most ``timeout`` [s]; None if nothing arrived."""
        if not self._open:
            raise LinkError(f"{self.uri}: read on a link that is not open")
        state = self._read_state(max(0.0, timeout))
        if state is not None:
            self._health.packets_rx += 1
            self._health.last_rx_us = state.t_us
        return state

    def send(self, cmd: Command) -> None:
        """Send one command; a non-finite value is rejected (LinkError), nothing is sent."""
        if not self._open:
            raise LinkError(f"{self.uri}: send on a link that is not open")
        a, b, c, d = cmd.theta_in, cmd.phi_in, cmd.v_z_in, cmd.yaw_rate
        # x - x is 0.0 for a finite x, nan for nan or an infinity: the sum is 0.0 exactly when all four are finite
        if (a - a) + (b - b) + (c - c) + (d - d) != 0.0:
            self._health.detail["bad_commands"] = self._health.detail.get("bad_commands", 0) + 1
            raise LinkError(f"{self.uri}: non-finite command not sent (theta_in={cmd.theta_in}, "
                            f"phi_in={cmd.phi_in}, v_z_in={cmd.v_z_in}, yaw_rate={cmd.yaw_rate})")
        self._send(cmd)
        self._health.packets_tx += 1

    def health(self) -> LinkHealth:
        """A copy of the counters (changing it changes nothing in the link)."""
        return replace(self._health, detail=dict(self._health.detail), video=self._video_health())

    def _video_health(self) -> dict[str, Any] | None:
        """Hook: the camera stream's counters for :meth:`health` (a new dict), None without video (this
        default)."""
        return None

    def drain_events(self) -> list[tuple[str, str]]:
        """The link's events since the last call as ``(kind, detail)``, oldest first; then none are kept."""
        out, self._link_events = self._link_events, []
        return out

    def _event(self, kind: str, detail: str) -> None:
        """Report an event of the link (for :meth:`drain_events`); at most 1000 are kept undrained."""
        if len(self._link_events) < 1000:
            self._link_events.append((kind, detail))

    def truth(self) -> Truth | None:
        """The simulated vehicle's noise-free state now (for metrics and plots); None on a real vehicle."""
        return None

    @property
    def flat_trim(self) -> bool | None:
        """Whether the vehicle was told it lies level while it reported itself on the ground (the
        AR.Drone's ``AT*FTRIM``): None on a link whose vehicle has no flat trim (this default)."""
        return None

    @property
    def vehicle_limits(self) -> VehicleLimits:
        """The largest commands the vehicle follows, as the link knows them; None where it does not (this
        default: none known, as for an in-process plant or a simulation)."""
        return VehicleLimits()

    @property
    def link_lost(self) -> bool:
        """The link's own verdict that the vehicle is not being heard now (the default: False, a link
        with no such verdict). Read it after ``read_state``: the links judge as they read."""
        return False

    # -- flight actions (links without them land/take off by command only) -------------------------
    def arm(self) -> None:
        """Arm the motors (a no-op for vehicles that arm on take-off, like the AR.Drone)."""
        self._do_action("arm")

    def takeoff(self) -> None:
        self._do_action("takeoff")

    def land(self) -> None:
        self._do_action("land")

    def emergency(self) -> None:
        self._do_action("emergency")

    def _do_action(self, name: FlightAction) -> None:
        if not self._open:
            raise LinkError(f"{self.uri}: {name} on a link that is not open")
        self._action(name)

    def _action(self, name: FlightAction) -> None:
        """Hook for flight actions (called on an open link only); the default accepts them (in-process
        plants fly already)."""

    # -- hooks -------------------------------------------------------------------------------------
    @abstractmethod
    def _open_link(self) -> None: ...

    @abstractmethod
    def _close_link(self) -> None: ...

    @abstractmethod
    def _read_state(self, timeout: float) -> VehicleState | None: ...

    @abstractmethod
    def _send(self, cmd: Command) -> None: ...
