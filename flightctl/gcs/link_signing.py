"""MAVLink 2 signing on the face's link (``protocols.mavlink_signing``), and SETUP_SIGNING.

With a key (:meth:`flightctl.gcs.face.GcsFace.enable_signing`) every frame sent is signed and only
correctly signed input passes (unsigned HEARTBEAT / RADIO_STATUS excepted, as the signing spec allows;
the rest is rejected and counted); replays (a timestamp not above the stream's last) are rejected, also
across restarts when the runtime passes the saved ``SigningState`` (``GcsFace.signing_state`` to save
it). Signatures are stamped by the ``signing_clock`` the face is given
(``flightctl.signing.wall_timestamp`` for a live face; none: they count up from the saved state or
SETUP_SIGNING's initial timestamp). Without a key ``GcsFace.unauthenticated`` is True and the first
HEARTBEAT from a ground station (``gcs_sysid``, MAV_TYPE_GCS) gets a STATUSTEXT WARNING
:data:`UNAUTHENTICATED_TEXT`.

SETUP_SIGNING (:meth:`LinkSigning.setup`) is refused (STATUSTEXT) while armed and for the all-zero key;
disarmed, the new key is applied to both directions at once (timestamps start at max(ours,
initial_timestamp)) and handed to the runtime to persist (``GcsFace.take_new_key``), the way PX4
accepts it (PX4: USB only; here: whoever can reach the face, which with signing on means the holder of
the current key: the codec rejects an unsigned SETUP_SIGNING).

:class:`LinkSigning` is a collaborator object rather than functions: it owns the key, the link id and
the timestamp source that a rotated key must keep, and applies them to the face's two codecs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flightctl.messages import Severity

UNAUTHENTICATED_TEXT = "Signing off: commands are unauthenticated"


class LinkSigning:
    """The signing state of the face's send (``tx``) and receive (``rx``) codecs."""

    def __init__(self, tx: Any, rx: Any, clock: Callable[[], int] | None) -> None:
        self._tx = tx
        self._rx = rx
        # the signing timestamp source (10 us units since 2015-01-01 UTC), the only clock the face reads;
        # None: no clock, timestamps count signed frames up from a saved state or SETUP_SIGNING's
        self._clock = clock
        self._key: bytes | None = None
        self._link_id = 0
        self._fn: Callable[[], int] | None = None
        self._new_key: bytes | None = None

    def enable(self, key: bytes, link_id: int = 0, state: Any = None,
               timestamp_fn: Callable[[], int] | None = None) -> None:
        """Sign with ``key`` from now on (see ``GcsFace.enable_signing``)."""
        from protocols.mavlink_signing import enable_signing, restore_state

        fn = timestamp_fn if timestamp_fn is not None else self._clock
        for codec in (self._tx, self._rx):
            enable_signing(codec, key, link_id=link_id, timestamp_fn=fn)
            if state is not None:
                restore_state(codec, state)
        self._key = bytes(key)
        self._link_id = link_id
        self._fn = fn

    @property
    def on(self) -> bool:
        return self._key is not None

    def rejected(self) -> int:
        """Inbound frames the signature check rejected."""
        from protocols.mavlink_signing import signing_counters

        return int(signing_counters(self._rx)["rejected"])

    def state(self) -> Any:
        """The ``SigningState`` to persist (highest timestamp sent/accepted, per-stream timestamps)."""
        from protocols.mavlink_signing import codec_state

        return codec_state(self._tx, self._rx)

    def take_new_key(self) -> bytes | None:
        """A key installed by an accepted SETUP_SIGNING since the last call (to persist), or None."""
        key, self._new_key = self._new_key, None
        return key

    def setup(self, msg: Any, armed: bool) -> tuple[str, int, str]:
        """SETUP_SIGNING ``msg``, applied unless refused: (the counter to bump, the STATUSTEXT severity
        and text to tell)."""
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        if armed:
            return "setup_signing_refused", Severity.WARNING, "SETUP_SIGNING refused: armed (disarm first)"
        if len(key) != 32 or key == bytes(32):
            return "setup_signing_refused", Severity.WARNING, "SETUP_SIGNING refused: a zero key would turn signing off"
        from protocols.mavlink_signing import SigningState, codec_state

        state = codec_state(self._tx, self._rx).merge(SigningState(int(msg.initial_timestamp)))
        self.enable(key, self._link_id, state=state, timestamp_fn=self._fn)
        self._new_key = key
        return "setup_signing_accepted", Severity.NOTICE, "Signing key updated"
