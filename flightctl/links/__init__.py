"""Links by URI scheme: a lazy registry table, never choose-by-trial (see ``base.Transport``).

Adding a link is one module with a ``Transport`` subclass and one entry here; the contract suite
(``tests/contract``) then runs against it too.
"""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from flightctl.links.base import LinkError, Transport
from flightctl.registry import LazyRegistry, UnknownNameError

REGISTRY: LazyRegistry[type[Transport]] = LazyRegistry("link scheme", {
    "inproc": ("flightctl.links.inproc", "InprocTransport"),
    "ardrone": ("flightctl.links.ardrone", "ArdroneTransport"),
    "mavlink": ("flightctl.links.mavlink", "MavlinkTransport"),
    "can": ("flightctl.links.can", "CanTransport"),
    "sitl": ("flightctl.links.sitl", "SitlTransport"),
})


def link_class(uri: str) -> type[Transport]:
    """The :class:`Transport` subclass for ``uri``'s scheme; LinkError (naming ``uri``) if there is none."""
    try:
        scheme = urlsplit(uri).scheme
    except ValueError as exc:
        raise LinkError(f"{uri!r}: not a link URI: {exc}") from exc
    try:
        return REGISTRY[scheme]
    except UnknownNameError as exc:
        raise LinkError(f"{uri!r}: {exc}") from None
    except (ImportError, AttributeError) as exc:
        raise LinkError(f"{uri!r}: link {scheme}:// is not available: {exc}") from exc


def open_link(uri: str, **options: Any) -> Transport:
    """Build (not yet open) the link for ``uri``."""
    return link_class(uri)(uri, **options)


__all__ = ["REGISTRY", "LinkError", "Transport", "link_class", "open_link"]
