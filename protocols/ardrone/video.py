"""The AR.Drone 2.0 video stream, sans-IO: PaVE (Parrot Video Encapsulation) frames over TCP 5555.

The drone sends each encoded H.264 frame (an Annex B access unit) behind a little-endian PaVE header
(the SDK 2.0's ``video_encapsulation.h``; node-ar-drone's ``PaVEParser`` reads it the same way):

======  ====  ======================================================================================
offset  size  field
======  ====  ======================================================================================
0       4     signature ``PaVE``
4       1     version (2 on firmware 2.x)
5       1     video_codec (4: H.264; :data:`CODEC_H264`)
6       2     header_size: 64, some firmwares 68 (the extra bytes are skipped)
8       4     payload_size: bytes of H.264 that follow the header
12      2+2   encoded_stream_width, encoded_stream_height (640 x 368 for the 360p stream: macroblocks)
16      2+2   display_width, display_height (640 x 360)
20      4     frame_number
24      4     timestamp [ms]
28      1+1   total_chunks, chunk_index
30      1     frame_type (1 IDR, 2 I, 3 P: :class:`FrameType`)
31      1     control (0 data; bit 0: an advertisement with no data; bit 1: the last frame of the stream)
32      4+4   stream_byte_position (low, high 32-bit words)
40      2     stream_id
42      1+1   total_slices, slice_index
44      1+1   header1_size, header2_size (the SPS and PPS sizes at the start of an I-frame's payload)
46      2     reserved
48      4     advertised_size
52      12    reserved
======  ====  ======================================================================================

:class:`PaveParser` takes bytes as TCP delivers them (any split: a header across reads, a frame
across many) and yields :class:`VideoFrame` values. What the Python AR.Drone libraries trip on is
handled and counted, never raised: bytes before the first header or between frames (``garbage``,
resynchronised on the next ``PaVE``), a 68-byte header, an advertisement with no payload, and a
frame cut short by a reconnect (:meth:`PaveParser.reset`, ``truncated``). A header that cannot be
a frame (a header_size below 64, a payload beyond :data:`MAX_PAYLOAD`) is skipped and counted as a
resync. The only exception it raises is :class:`VideoError`, for misuse (non-bytes input).
:func:`encode_frame` builds the wire bytes of one frame (the emulated drone's side).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import IntEnum

SIGNATURE = b"PaVE"
HEADER_SIZE = 64
"""The SDK's header size; firmwares that send 68 bytes pad the end (``header_size`` says so)."""
MAX_PAYLOAD = 1 << 20
"""[bytes] the largest frame accepted (a 720p I-frame is well under 200 kB); more: a corrupt header."""
CODEC_H264 = 4
CONTROL_ADVERTISEMENT = 1
CONTROL_LAST_FRAME = 2
_HEADER = struct.Struct("<4sBBHIHHHHIIBBBBIIHBBBBHI12s")
assert _HEADER.size == HEADER_SIZE


class FrameType(IntEnum):
    """PaVE frame types (``frame_type``)."""

    UNKNOWN = 0
    IDR = 1  # the SPS and PPS headers, then an I-frame: a decoder can start here
    I = 2  # noqa: E741 - the SDK's name
    P = 3


class VideoError(ValueError):
    """The parser was misused (input that is not bytes); a bad stream is never an error, it is counted."""


@dataclass(frozen=True, slots=True)
class PaveHeader:
    """One PaVE header (fields as in the module's table)."""

    version: int
    video_codec: int
    header_size: int
    payload_size: int
    encoded_width: int
    encoded_height: int
    display_width: int
    display_height: int
    frame_number: int
    timestamp_ms: int
    total_chunks: int = 1
    chunk_index: int = 0
    frame_type: int = FrameType.P
    control: int = 0
    stream_byte_position: int = 0
    stream_id: int = 0
    total_slices: int = 1
    slice_index: int = 0
    header1_size: int = 0
    header2_size: int = 0
    advertised_size: int = 0

    @property
    def is_keyframe(self) -> bool:
        return self.frame_type in (FrameType.IDR, FrameType.I)


@dataclass(frozen=True, slots=True)
class VideoFrame:
    """A frame as it came: its header and its H.264 payload (an Annex B access unit, not decoded)."""

    header: PaveHeader
    payload: bytes


@dataclass
class ParserStats:
    """What the parser saw: frames, payload bytes, bytes skipped to find a header (``garbage``), the
    times it had to look for a header again (``resyncs``), frames cut by a reset (``truncated``),
    advertisements without data, gaps in the frame numbers (``gaps``: frames missing between two), headers
    whose payload size lied (``bad_sizes``: the next frame's header found inside the payload they claimed;
    such a frame is dropped, its bytes counted as garbage)."""

    frames: int = 0
    payload_bytes: int = 0
    garbage: int = 0
    resyncs: int = 0
    truncated: int = 0
    advertisements: int = 0
    gaps: int = 0
    long_headers: int = 0
    bad_sizes: int = 0
    extra: dict[str, int] = field(default_factory=dict)


def decode_header(data: bytes | bytearray | memoryview) -> PaveHeader:
    """The header at the start of ``data`` (at least 64 bytes, starting with ``PaVE``)."""
    if len(data) < HEADER_SIZE:
        raise VideoError(f"a PaVE header is {HEADER_SIZE} bytes, got {len(data)}")
    (sig, version, codec, hsize, psize, ew, eh, dw, dh, number, ts, chunks, chunk, ftype, control, pos_lo,
     pos_hi, stream_id, slices, slice_i, h1, h2, _res, advertised, _res2) = _HEADER.unpack_from(bytes(data[:64]))
    if sig != SIGNATURE:
        raise VideoError(f"not a PaVE header: signature {sig!r}")
    return PaveHeader(version, codec, hsize, psize, ew, eh, dw, dh, number, ts, chunks, chunk, ftype, control,
                      pos_lo | pos_hi << 32, stream_id, slices, slice_i, h1, h2, advertised)


def encode_header(h: PaveHeader) -> bytes:
    """The header's wire bytes (``header_size`` of them: a 68 pads 4 zero bytes after the 64)."""
    pos = h.stream_byte_position
    raw = _HEADER.pack(SIGNATURE, h.version, h.video_codec, h.header_size, h.payload_size, h.encoded_width,
                       h.encoded_height, h.display_width, h.display_height, h.frame_number & 0xFFFFFFFF,
                       h.timestamp_ms & 0xFFFFFFFF, h.total_chunks, h.chunk_index, h.frame_type, h.control,
                       pos & 0xFFFFFFFF, (pos >> 32) & 0xFFFFFFFF, h.stream_id, h.total_slices, h.slice_index,
                       h.header1_size, h.header2_size, 0, h.advertised_size, bytes(12))
    return raw + bytes(max(0, h.header_size - HEADER_SIZE))


def encode_frame(payload: bytes, frame_number: int, timestamp_ms: int, frame_type: FrameType = FrameType.P,
                 width: int = 640, height: int = 360, header_size: int = HEADER_SIZE, stream_position: int = 0,
                 sps_size: int = 0, pps_size: int = 0) -> bytes:
    """One frame on the wire: a PaVE header (H.264, 640x360 shown from a 640x368 encoding by default)
    and ``payload``. ``stream_position``: the bytes of payload sent before this frame."""
    h = PaveHeader(version=2, video_codec=CODEC_H264, header_size=header_size, payload_size=len(payload),
                   encoded_width=width, encoded_height=(height + 15) // 16 * 16, display_width=width,
                   display_height=height, frame_number=frame_number, timestamp_ms=timestamp_ms,
                   frame_type=frame_type, stream_byte_position=stream_position, header1_size=sps_size,
                   header2_size=pps_size, advertised_size=len(payload))
    return encode_header(h) + bytes(payload)


class PaveParser:
    """PaVE frames from a TCP byte stream (see the module docstring). Bounded memory: at most one
    frame (header + :data:`MAX_PAYLOAD`) is buffered."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._last_number: int | None = None
        self._skipped = False  # bytes were skipped since the last header
        self.stats = ParserStats()

    def feed(self, data: bytes | bytearray | memoryview) -> Iterator[VideoFrame]:
        """Take the next bytes of the stream; yield every frame they complete."""
        if not isinstance(data, bytes | bytearray | memoryview):
            raise VideoError(f"feed() takes bytes, got {type(data).__name__}")
        self._buf += data
        while True:
            frame = self._next()
            if frame is None:
                return
            yield frame

    def reset(self) -> None:
        """The connection was lost (a reconnect follows): a frame in progress is dropped (counted)."""
        if self._buf:
            self.stats.truncated += 1
        self._buf.clear()

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def _next(self) -> VideoFrame | None:
        buf, st = self._buf, self.stats
        while True:
            start = buf.find(SIGNATURE)
            if start < 0:
                keep = 3  # a signature may be split across reads: keep its possible first bytes
                drop = max(0, len(buf) - keep)
                while drop < len(buf) and not SIGNATURE.startswith(bytes(buf[drop:])):
                    drop += 1
                st.garbage += drop
                self._skipped = self._skipped or drop > 0
                del buf[:drop]
                return None
            if start:
                st.garbage += start
                self._skipped = True
                del buf[:start]
            if self._skipped:  # a header found again after skipping bytes
                st.resyncs += 1
                self._skipped = False
            if len(buf) < HEADER_SIZE:
                return None
            h = decode_header(buf)
            if h.header_size < HEADER_SIZE or h.payload_size > MAX_PAYLOAD or h.header_size > 1024:
                st.garbage += 4  # not a real header (corruption): look for the next one
                self._skipped = True
                del buf[:4]
                continue
            if h.control & CONTROL_ADVERTISEMENT:
                st.advertisements += 1
                del buf[:h.header_size]
                continue
            end = h.header_size + h.payload_size
            inside = _next_header_inside(buf, h, min(end, len(buf)))
            if inside is not None:  # the payload size lied: the next frame starts inside it
                st.bad_sizes += 1
                st.garbage += inside
                self._skipped = True
                del buf[:inside]
                continue
            if len(buf) < end:
                return None
            payload = bytes(buf[h.header_size:end])
            del buf[:end]
            if h.header_size > HEADER_SIZE:
                st.long_headers += 1
            if self._last_number is not None and h.frame_number > self._last_number + 1:
                st.gaps += h.frame_number - self._last_number - 1
            self._last_number = h.frame_number
            st.frames += 1
            st.payload_bytes += len(payload)
            return VideoFrame(h, payload)


NEXT_FRAMES = 30
"""A header found inside a payload counts as the next frame's when its number is at most this far ahead."""


def _next_header_inside(buf: bytearray, h: PaveHeader, limit: int) -> int | None:
    """Where, inside the payload ``h`` claims (up to ``limit``), the header of a frame after it starts: the same
    version and codec, a sane size, a frame number 1..NEXT_FRAMES ahead (a payload's bytes spelling ``PaVE`` by
    chance are not that); None without one (yet)."""
    pos = buf.find(SIGNATURE, h.header_size, limit)
    while pos >= 0 and pos + HEADER_SIZE <= len(buf):
        n = decode_header(buf[pos:pos + HEADER_SIZE])
        if (n.version == h.version and n.video_codec == h.video_codec and HEADER_SIZE <= n.header_size <= 1024
                and n.payload_size <= MAX_PAYLOAD and 0 < n.frame_number - h.frame_number <= NEXT_FRAMES):
            return pos
        pos = buf.find(SIGNATURE, pos + 1, limit)
    return None


__all__ = [
    "CODEC_H264",
    "HEADER_SIZE",
    "MAX_PAYLOAD",
    "FrameType",
    "PaveHeader",
    "PaveParser",
    "ParserStats",
    "VideoError",
    "VideoFrame",
    "decode_header",
    "encode_frame",
    "encode_header",
]
