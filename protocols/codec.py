"""The MAVLink 2 codec object of every flightctl endpoint: :class:`MavlinkCodec`.

pymavlink's generated ``MAVLink`` (``pymavlink.dialects.v20.common``) with no file attached and robust
parsing on, plus what flightctl's endpoints need from it as declared members instead of attributes
set on pymavlink's object from outside:

* ``fastpath`` (constructor argument and attribute): :mod:`protocols.hil` builds and parses the
  lockstep link's per-step frames with ``struct`` instead of pymavlink message objects (the same
  bytes, see that module). False: pymavlink for everything. An option of one codec, so two codecs in
  one process may differ (the tests compare them side by side).
* :meth:`MavlinkCodec.check_signature`: pymavlink's check, except that a frame whose signature is
  wrong leaves the replay table as it was. pymavlink records a stream's timestamp *before* it checks
  the signature, so one forged frame with a huge timestamp would make every later genuine frame of
  that stream "old" (a lock-out by anyone who can send one datagram). Only a correctly signed frame
  moves a stream forward. Signing itself is switched on with :func:`protocols.mavlink_signing.enable_signing`.

Build one with :func:`protocols.mavlink.new_codec`.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["MavlinkCodec"]


class MavlinkCodec(mavlink2.MAVLink):
    """A MAVLink 2 encoder/decoder with no file, robust parsing and flightctl's options (module doc)."""

    def __init__(self, src_system: int = 1, src_component: int = 1, *, fastpath: bool = True) -> None:
        super().__init__(None, srcSystem=src_system, srcComponent=src_component)
        self.robust_parsing = True
        self.fastpath: bool = bool(fastpath)
        """Encode/decode :mod:`protocols.hil`'s per-step frames without pymavlink objects."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        """pymavlink's signature and replay check; a frame that fails it does not move its stream."""
        table = self.signing.stream_timestamps
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        had = stream_key in table
        before = table.get(stream_key)
        ok = bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        if not ok:
            if had:
                assert before is not None
                table[stream_key] = before
            else:
                table.pop(stream_key, None)
        return ok
