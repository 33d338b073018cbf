"""H.264 access units -> images, with PyAV (FFmpeg's own decoder). Imported only by a consumer that needs
pixels (the ``tags://`` source, ``log plot``'s contact sheet): passing frames through never decodes.

FFmpeg releases the GIL while it decodes, so a decoder on its own thread does not hold the loop up.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


class VideoDecodeError(RuntimeError):
    """PyAV is missing, or a stream could not be decoded at all (a bad frame is counted, not raised)."""


class H264Decoder:
    """Decodes one camera's access units in order. A decoder starts at a keyframe: frames before the
    first one are skipped (``waiting``); a frame FFmpeg rejects (``errors``) or can only partly conceal
    (``corrupt``) is counted, and the decoder waits for the next keyframe; an empty access unit is
    skipped (``empty``), never handed to FFmpeg (which would take it for the end of the stream)."""

    def __init__(self) -> None:
        try:
            import av  # noqa: PLC0415 - FFmpeg's libraries load only when pixels are needed
        except ImportError as exc:  # pragma: no cover - av is a dependency
            raise VideoDecodeError(f"decoding video needs PyAV (pip install av): {exc}") from exc
        self._av = av
        self._ctx: Any = av.CodecContext.create("h264", "r")
        self._started = False
        self.decoded = 0
        self.waiting = 0
        self.errors = 0
        self.empty = 0
        self.corrupt = 0

    def resync(self) -> None:
        """Wait for the next keyframe: a frame before the next one was lost (the P-frames after it would be
        decoded against a reference that is gone, into pictures FFmpeg does not flag as corrupt)."""
        self._started = False

    def decode(self, data: bytes, keyframe: bool, fmt: str = "gray") -> list[NDArray[np.uint8]]:
        """The images one access unit completes (usually one), as ``fmt`` arrays (``gray``: HxW,
        ``bgr24``: HxWx3, OpenCV's order)."""
        if not data:  # an empty packet is FFmpeg's end of stream: every frame after it would fail
            self.empty += 1
            return []
        if not self._started:
            if not keyframe:
                self.waiting += 1
                return []
            self._started = True
        try:
            frames = self._ctx.decode(self._av.Packet(data))
        except self._av.FFmpegError:
            self.errors += 1
            self._started = False
            return []
        out = []
        for f in frames:
            if getattr(f, "is_corrupt", False):  # partly concealed by FFmpeg: not an image to measure on
                self.corrupt += 1
                self._started = False  # wait for the next keyframe for a clean picture
                continue
            out.append(f.to_ndarray(format=fmt))
        self.decoded += len(out)
        return out


__all__ = ["H264Decoder", "VideoDecodeError"]
