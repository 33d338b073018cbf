"""Links by URI scheme: a lazy registry table, never choose-by-trial (see ``base.Transport``).

Adding a link is one module with a ``Transport`` subclass and one entry here.
"""

from __future__ import annotations

import importlib
from typing import Any
from urllib.parse import urlsplit

from flightctl.links.base import LinkError, Transport

REGISTRY: dict[str, tuple[str, str]] = {
    "inproc": ("flightctl.links.inproc", "InprocTransport"),
    "ardrone": ("flightctl.links.ardrone", "ArdroneTransport"),
    "mavlink": ("flightctl.links.mavlink", "MavlinkTransport"),
    "can": ("flightctl.links.can", "CanTransport"),
    "sitl": ("flightctl.links.sitl", "SitlTransport"),
}


def link_class(uri: str) -> type[Transport]:
    scheme = urlsplit(uri).scheme
    if scheme not in REGISTRY:
        raise LinkError(f"unknown link scheme {scheme!r} in {uri!r}; known: {sorted(REGISTRY)}")
    module, name = REGISTRY[scheme]
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise LinkError(f"link {scheme}:// is not available: {exc}") from exc
    return cls  # type: ignore[no-any-return]


def open_link(uri: str, **options: Any) -> Transport:
    """Build (not yet open) the link for ``uri``."""
    return link_class(uri)(uri, **options)


__all__ = ["REGISTRY", "LinkError", "Transport", "link_class", "open_link"]
