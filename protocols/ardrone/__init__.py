"""Parrot AR.Drone 1.0/2.0 wire protocol, sans-IO (no sockets, clocks or threads).

* :mod:`.at`: AT commands (client -> drone, UDP 5556): one frozen dataclass per command,
  ``encode()``, :func:`pack_datagrams`, and a liberal :func:`parse_datagram`.
* :mod:`.navdata`: navdata packets (drone -> client, UDP 5554): :func:`decode_navdata`,
  :func:`encode_navdata`, the :class:`DroneState` bitfield and option dataclasses in the drone's
  units (millidegrees, mm, mm/s).
* :mod:`.session`: the link state machines, :class:`ClientSession` (flightctl) and
  :class:`DroneSession` (the SITL's emulated drone).

Each module docstring records the choices made where the protocol sources disagree.
"""

from . import at, navdata, session
from .at import *  # noqa: F403
from .at import __all__ as _at_all
from .navdata import *  # noqa: F403
from .navdata import __all__ as _navdata_all
from .session import *  # noqa: F403
from .session import __all__ as _session_all

__all__ = ["at", "navdata", "session", *_at_all, *_navdata_all, *_session_all]
