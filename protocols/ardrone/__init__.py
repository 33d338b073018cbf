"""Parrot AR.Drone 1.0/2.0 wire protocol, sans-IO (no sockets, clocks or threads).

* :mod:`.at`: AT commands (client -> drone, UDP 5556): one frozen dataclass per command,
  ``encode()``, :func:`pack_datagrams`, and a liberal :func:`parse_datagram`.
* :mod:`.navdata`: navdata packets (drone -> client, UDP 5554): :func:`decode_navdata`,
  :func:`encode_navdata`, the :class:`DroneState` bitfield and option dataclasses in the drone's
  units (millidegrees, mm, mm/s).
* the link state machines: :mod:`.client` (:class:`ClientSession`, flightctl's side) and
  :mod:`.drone` (:class:`DroneSession`, the SITL's emulated drone); the events they return in
  :mod:`.events`; ports, timing and how the two work together in :mod:`.link`.

Each module docstring records the choices made where the protocol sources disagree.
"""

from . import at, client, drone, events, link, navdata
from .at import *  # noqa: F403
from .at import __all__ as _at_all
from .client import *  # noqa: F403
from .client import __all__ as _client_all
from .drone import *  # noqa: F403
from .drone import __all__ as _drone_all
from .events import *  # noqa: F403
from .events import __all__ as _events_all
from .link import *  # noqa: F403
from .link import __all__ as _link_all
from .navdata import *  # noqa: F403
from .navdata import __all__ as _navdata_all

__all__ = ["at", "client", "drone", "events", "link", "navdata", *_at_all, *_navdata_all, *_link_all, *_events_all,
           *_client_all, *_drone_all]
