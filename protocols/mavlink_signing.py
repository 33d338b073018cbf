"""MAVLink 2 message signing on a flightctl codec (``protocols.mavlink.new_codec``): sans-IO helpers.

No sockets, no clocks and no files: the caller passes the clock as ``timestamp_fn`` (see
:func:`signing_timestamp`) and the bytes of a key file to :func:`parse_key`; reading and writing key
and timestamp files is ``flightctl.signing``'s (the SITL reads its key file itself). Used by both
MAVLink faces of flightctl (the GCS face and the ``mavlink://`` vehicle link) and by the SITL's
MAVLink vehicle.

Key file content (``--mavlink-key FILE``)
-----------------------------------------

:func:`parse_key` accepts the 32-byte secret in either form:

* **hex**: 64 hex digits (upper or lower case), optionally with a ``0x`` prefix, surrounding
  whitespace and a trailing newline (what ``openssl rand -hex 32 > key`` or ``python -c "import
  secrets; print(secrets.token_hex(32))"`` writes); or
* **raw**: exactly 32 bytes (``head -c 32 /dev/urandom > key``).

Anything else raises :class:`SigningKeyError`. An all-zero key is refused (PX4 treats it as
"signing disabled").

What signing does here (MAVLink 2 signing, ``mavlink/mavlink:doc/MAVLink2.md``; pymavlink's
``MAVLink.check_signature``)
----------------------------------------------------------------------------------------

* Every outgoing frame gets the 13-byte signature (link id, 48-bit timestamp in 10 us units since
  2015-01-01 00:00 UTC, first 48 bits of SHA-256(key + frame + link id + timestamp)).
* Incoming frames: a good signature is accepted; an unsigned or wrongly signed frame is accepted
  only if the accept callback allows its message id (:func:`allow_unsigned`: HEARTBEAT and
  RADIO_STATUS by default, as PX4 does; :func:`reject_unsigned` allows nothing).
  Rejected frames surface from ``parse_buffer`` as ``BAD_DATA`` with reason ``Invalid signature``
  and are counted in ``codec.signing.reject_count`` (unsigned or bad signature) and
  ``badsig_count`` (signed, signature wrong); :func:`signing_counters` reads them.
* Replay: per (link id, sysid, compid) stream the timestamp must strictly increase; a new stream
  more than 60 s behind our own timestamp is rejected (pymavlink).
* **Forged-timestamp lock-out fixed**: pymavlink records a stream's timestamp *before* it checks
  the signature, so one forged frame with a huge timestamp would make every later genuine frame
  "old". The codec's own ``check_signature`` (:class:`protocols.codec.MavlinkCodec`) restores the
  stream table when the signature is wrong (only a correctly signed frame moves a stream forward);
  :func:`enable_signing` therefore takes only such a codec.
* Restarts (:class:`SigningState`, :func:`codec_state`, :func:`restore_state`): the highest timestamp
  sent or accepted and every stream's last accepted timestamp, as a value (JSON with
  :meth:`SigningState.to_json`), restored at start so a restarted vehicle sends timestamps above the
  last run's and rejects a replay of any frame the last run accepted -- without it a fresh stream
  table accepts any captured frame less than 60 s old. Where it is kept (``KEY.timestamp``, written
  atomically at most every few seconds and on close) is ``flightctl.signing``'s business.
* Our own timestamp never falls behind the clock: pymavlink only adds 1 (10 us) per signed frame,
  so a long-running sender at 100 frames/s would lag real time by ~1 s per s and a freshly started
  peer would reject it as a stale new stream after a minute. :func:`enable_signing` makes
  ``codec.signing.timestamp`` read as ``max(stored, timestamp_fn())``.
"""

from __future__ import annotations

import binascii
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from protocols.codec import MavlinkCodec

__all__ = [
    "DEFAULT_UNSIGNED_OK",
    "KEY_LEN",
    "SIGNING_EPOCH_UNIX",
    "SigningKeyError",
    "SigningState",
    "allow_unsigned",
    "codec_state",
    "disable_signing",
    "enable_signing",
    "make_allow_unsigned",
    "parse_key",
    "reject_unsigned",
    "restore_state",
    "signing_counters",
    "signing_timestamp",
]

KEY_LEN = 32
SIGNING_EPOCH_UNIX = 1420070400
"""2015-01-01 00:00:00 UTC, the origin of MAVLink signing timestamps."""
DEFAULT_UNSIGNED_OK: frozenset[int] = frozenset(
    {mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_RADIO_STATUS}
)
"""Message ids that may pass unsigned when signing is on (PX4 and ArduPilot allow RADIO_STATUS;
HEARTBEAT lets a peer be discovered before its signing is set up)."""


class SigningKeyError(ValueError):
    """A key (or a key file's content) that is not a usable 32-byte secret."""


def parse_key(data: bytes, source: str | None = None) -> bytes:
    """The 32-byte secret from a key file's content (hex text or 32 raw bytes). ``source`` (the
    file's name) starts the message of the :class:`SigningKeyError` raised for a bad key."""
    try:
        return _parse_key(data)
    except SigningKeyError as exc:
        if source is None:
            raise
        raise SigningKeyError(f"{source}: {exc}") from exc


def _parse_key(data: bytes) -> bytes:
    text = data.strip()
    if text[:2].lower() == b"0x":
        text = text[2:]
    key: bytes | None = None
    if len(text) == 2 * KEY_LEN:
        try:
            key = binascii.unhexlify(text)
        except (binascii.Error, ValueError):
            key = None
    if key is None and len(data) == KEY_LEN:
        key = bytes(data)
    if key is None:
        raise SigningKeyError(
            f"a MAVLink signing key is 32 bytes: 64 hex digits or 32 raw bytes (got {len(data)} bytes)"
        )
    if key == bytes(KEY_LEN):
        raise SigningKeyError("the all-zero key means 'signing disabled' (PX4); use a random key")
    return key


def signing_timestamp(unix_s: float) -> int:
    """A MAVLink signing timestamp (10 us units since 2015-01-01 UTC) for a Unix time [s]."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX) * 100_000))


def make_allow_unsigned(ids: Iterable[int]) -> Callable[[Any, int], bool]:
    """An ``allow_unsigned_callback`` that lets exactly the message ids ``ids`` pass unsigned."""
    allowed = frozenset(int(i) for i in ids)

    def _allow(_mav: Any, msg_id: int) -> bool:
        return msg_id in allowed

    return _allow


allow_unsigned = make_allow_unsigned(DEFAULT_UNSIGNED_OK)
"""The default accept callback: HEARTBEAT and RADIO_STATUS may pass unsigned, nothing else."""


def reject_unsigned(_mav: Any, _msg_id: int) -> bool:
    """The strict accept callback: every unsigned or wrongly signed frame is rejected."""
    return False


class _ClockedSigning(mavlink2.MAVLinkSigning):
    """``MAVLinkSigning`` whose ``timestamp`` never reads behind ``timestamp_fn()``."""

    def __init__(self, timestamp_fn: Callable[[], int]) -> None:
        self._fn = timestamp_fn
        self._ts = 0
        super().__init__()

    @property  # type: ignore[override]
    def timestamp(self) -> int:
        return max(self._ts, int(self._fn()))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._ts = int(value)


def enable_signing(
    codec: MavlinkCodec,
    key: bytes,
    link_id: int = 0,
    timestamp_fn: Callable[[], int] | None = None,
    *,
    allow_unsigned_callback: Callable[[Any, int], bool] | None = allow_unsigned,
    sign_outgoing: bool = True,
) -> None:
    """Turn MAVLink 2 signing on for ``codec`` (both directions).

    codec: a :class:`protocols.codec.MavlinkCodec` (``protocols.mavlink.new_codec``), whose
    ``check_signature`` keeps forged timestamps out of the replay table (TypeError for another codec).
    key: the 32-byte secret (:func:`parse_key`). link_id: 0..255, our link's id in the signature
    (use a different one per physical link). timestamp_fn: returns the current signing timestamp
    (:func:`signing_timestamp` of the wall clock; None = a counter starting at 0, for tests).
    allow_unsigned_callback: which unsigned/badly signed message ids still pass (default
    :func:`allow_unsigned`; pass :func:`reject_unsigned` to reject all). Counters are kept in
    ``codec.signing`` (:func:`signing_counters`).
    """
    if not isinstance(codec, MavlinkCodec):
        raise TypeError(f"signing needs a protocols.mavlink.new_codec codec, not {type(codec).__name__}")
    if len(key) != KEY_LEN:
        raise SigningKeyError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    if not 0 <= int(link_id) <= 255:
        raise ValueError(f"link_id {link_id} outside 0..255")
    fn = timestamp_fn if timestamp_fn is not None else (lambda: 0)
    old = codec.signing
    signing = _ClockedSigning(fn)
    signing.stream_timestamps = dict(old.stream_timestamps)
    signing.timestamp = old.timestamp
    signing.secret_key = bytes(key)
    signing.link_id = int(link_id)
    signing.sign_outgoing = sign_outgoing
    signing.allow_unsigned_callback = allow_unsigned_callback
    codec.signing = signing


def disable_signing(codec: mavlink2.MAVLink) -> None:
    """Signing off: nothing signed, every frame accepted (the stream table is kept)."""
    codec.signing.secret_key = None
    codec.signing.sign_outgoing = False
    codec.signing.allow_unsigned_callback = None


def signing_counters(codec: mavlink2.MAVLink) -> dict[str, int]:
    """The codec's signing counters: good, bad (signed but wrong), unsigned_accepted, rejected."""
    s = codec.signing
    return {
        "good": int(s.goodsig_count),
        "bad": int(s.badsig_count),
        "unsigned_accepted": int(s.unsigned_count),
        "rejected": int(s.reject_count),
    }


# ---------------------------------------------------------------------------------------------------
# state that must survive a restart (stored by flightctl.signing)

StreamKey = tuple[int, int, int]  # (link id, sysid, compid), pymavlink's stream table key


@dataclass
class SigningState:
    """What must survive a restart: our highest timestamp and each stream's last accepted one."""

    timestamp: int = 0
    streams: dict[StreamKey, int] = field(default_factory=dict)

    def merge(self, other: SigningState) -> SigningState:
        streams = dict(self.streams)
        for k, v in other.streams.items():
            streams[k] = max(v, streams.get(k, 0))
        return SigningState(max(self.timestamp, other.timestamp), streams)

    def to_json(self) -> str:
        return json.dumps({"v": 1, "timestamp": int(self.timestamp),
                           "streams": [[*k, int(v)] for k, v in sorted(self.streams.items())]})

    @classmethod
    def from_json(cls, text: str) -> SigningState:
        doc = json.loads(text)
        ts = int(doc.get("timestamp", 0))
        streams: dict[StreamKey, int] = {}
        for row in doc.get("streams", []):
            link, sysid, compid, t = (int(v) for v in row)
            streams[(link, sysid, compid)] = t
        if ts < 0 or any(v < 0 for v in streams.values()):
            raise ValueError("negative signing timestamp")
        return cls(ts, streams)


def codec_state(*codecs: mavlink2.MAVLink) -> SigningState:
    """The signing state of one or more codecs (the highest timestamps, the union of stream tables)."""
    out = SigningState()
    for codec in codecs:
        s = codec.signing
        streams = {(int(k[0]), int(k[1]), int(k[2])): int(v) for k, v in s.stream_timestamps.items()}
        out = out.merge(SigningState(int(s.timestamp), streams))
    return out


def restore_state(codec: mavlink2.MAVLink, state: SigningState) -> None:
    """Start ``codec`` above a saved state: our next timestamp > state.timestamp, and each saved stream
    accepts only timestamps above its saved one (a replay of the last run's frames is rejected)."""
    s = codec.signing
    if state.timestamp >= int(s.timestamp):
        s.timestamp = state.timestamp + 1
    table = s.stream_timestamps
    for k, v in state.streams.items():
        if v > table.get(k, -1):
            table[k] = v
