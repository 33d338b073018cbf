"""``tags://bottom[?options]``: the drone's position and heading from the tags on the floor, seen by its
bottom camera in the link's video (``fly --position tags://bottom``, which also turns the bottom camera's
video on).

The frames come from the link's :class:`~flightctl.video.frames.VideoFeed` (``attach_video``), two at
most queued (a late frame is dropped, counted, never waited for). On a thread of its own the source
decodes each one (PyAV, :class:`~flightctl.video.decode.H264Decoder`), finds the tags (``cv2.aruco``, the
map's family, sub-pixel corners), solves the camera's pose from every seen tag's corners at once
(``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE`` for a flat map, ``SOLVEPNP_SQPNP`` otherwise, then
Levenberg-Marquardt), and turns it into the drone's position and yaw with the camera's mounting
(``cameras.toml``). FFmpeg and OpenCV release the GIL while they work, so the flight's loop keeps its
timing. The fix's time is the frame's arrival minus the video ``latency`` (capture to arrival).

Gating (each rejection counted by reason in ``rejected``): ``no_tags`` (no tag of the map in the frame),
``reprojection`` (the corners' RMS reprojection error above ``max_reproj`` px), ``tilt`` (no pose solution
tilted less than ``max_tilt`` from level with the tags in front of the camera), ``below_floor`` (the
camera under the tags' plane), then :mod:`protocols.mocap`'s ``stale`` (older than ``max_age``) and
``out_of_order``.

The fix's std (per axis) is a first-order model of the pose's sensitivity to corner noise, with ``N``
corners seen at mean depth ``d`` [m], spread ``L`` [m] (twice the corners' RMS distance from their
centroid: about 1.4 x the tag's edge for one tag), the focal length ``f = sqrt(fx fy)`` [px] and the
pixel noise ``s`` = the RMS reprojection error corrected for the 6 fitted degrees of freedom, at least
1 px (the residual misses the corners' common bias: with 1 px the model's std covers the errors measured
on the SITL's images, bench/tags.py)::

    sigma_xy = 2/sqrt(N) * s d / f * sqrt(1 + (d / L)^4)     (direction to the tags, and the tilt they give)
    sigma_z  = 2/sqrt(N) * s d^2 / (f L)                      (the tags' apparent size)

each combined with ``sigma`` (the floor: how well the tags are laid, root sum of squares).

Options (query string): ``map`` (the tag map, a path or a name in the config folder; default
``tags.toml``), ``cameras`` (default ``cameras.toml``), ``sigma`` [m] (0.005), ``latency`` [s] (0.075:
the AR.Drone 2.0's video delay as tum_ardrone models it), ``max_age`` [s] (0.3), ``max_reproj`` [px]
(2.0), ``max_tilt`` [deg] (35), ``yaw`` (1, the default: the tags' heading corrects the one the
horizontal loops are closed in; 0: not used).

Health (``health()``): :mod:`protocols.mocap`'s counts (rate, age, gaps, accepted and rejected by reason)
and ``video`` (a feed is attached), ``frames`` (received), ``frames_dropped`` (lost behind a busy decoder),
``decoded``, ``decode_errors`` (frames FFmpeg refused, empty ones), ``waiting_keyframe`` (frames before
a keyframe: at the start, after an error, and after a gap in the frame numbers), ``frames_skipped`` (the
frames of those gaps: the decoder never saw them, so the P-frames after one are not decoded, their
pictures would be built on a reference that is gone), ``decoder_resets`` (the decoder made anew after 5
errors in a row), ``tags_seen`` (tags of the map in the last decoded frame), ``tags_seen_max``, ``unknown_tags``
(detections with an id not in the map), ``reproj_px_p50``, ``process_ms_p50`` (decode + detect + solve).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

import numpy as np
from numpy.typing import NDArray

from flightctl.config import ConfigError, config_file, load_toml, resolve_config
from flightctl.position.base import PositionSource, PositionSourceError
from flightctl.position.mavlink import YAW_VALUES
from protocols.mocap import AcceptedFix, MocapConfig, MocapStream, PositionFix
from protocols.vision import TAG_FAMILIES, CameraModel, TagMap, attitude_from_rotation, camera_models, tag_map

TAG_REJECT_REASONS = ("no_tags", "reprojection", "tilt", "below_floor")
"""The reasons a frame gives no fix, besides :data:`protocols.mocap.REJECT_REASONS`."""

DEFAULT_LATENCY_S = 0.075
"""[s] the bottom camera's capture-to-arrival delay assumed by default (tum_ardrone's video delay)."""

PIXEL_NOISE_FLOOR_PX = 1.0
"""[px] the least corner noise the sigma model assumes (sub-pixel refinement on compressed video)."""

_DECODER_RESET_ERRORS = 5  # decode errors in a row after which the decoder is made anew
_SHIPPED = ("tags.toml", "cameras.toml")  # the defaults: the config folder's (or shipped) file, never the cwd's
_FLOAT_OPTIONS = ("sigma", "latency", "max_age", "max_reproj", "max_tilt")
_OPTIONS = ("map", "cameras", *_FLOAT_OPTIONS, "yaw")


@dataclass(frozen=True, slots=True)
class TagsConfig:
    """The options of a ``tags://`` URI (module docstring)."""

    camera: str = "bottom"
    map_file: str = "tags.toml"
    cameras_file: str = "cameras.toml"
    sigma: float = 0.005
    latency: float = DEFAULT_LATENCY_S
    max_age: float = 0.3
    max_reproj: float = 2.0
    max_tilt: float = 35.0
    yaw: bool = True

    def __post_init__(self) -> None:
        if not (self.sigma > 0.0 and math.isfinite(self.sigma)):
            raise ValueError(f"sigma={self.sigma}: want a positive number [m]")
        if not (0.0 <= self.latency < 2.0):
            raise ValueError(f"latency={self.latency}: want [0, 2) s")
        if not (self.max_age > self.latency and math.isfinite(self.max_age)):
            raise ValueError(f"max_age={self.max_age}: want more than the latency ({self.latency} s)")
        if not (self.max_reproj > 0.0 and math.isfinite(self.max_reproj)):
            raise ValueError(f"max_reproj={self.max_reproj}: want a positive number [px]")
        if not (0.0 < self.max_tilt <= 90.0):
            raise ValueError(f"max_tilt={self.max_tilt}: want (0, 90] deg")


def parse_tags_uri(uri: str) -> TagsConfig:
    """``tags://bottom?sigma=0.01&latency=0.1`` -> :class:`TagsConfig`; PositionSourceError if malformed."""
    usage = f"want tags://bottom[?{'&'.join(f'{k}=...' for k in _OPTIONS)}]"
    if not uri.startswith("tags://"):
        raise PositionSourceError(f"{uri!r}: {usage}")
    camera, _, query = uri[len("tags://"):].partition("?")
    if camera != "bottom":
        raise PositionSourceError(f"{uri!r}: camera {camera!r}: only the bottom camera sees the floor's tags; {usage}")
    opts: dict[str, Any] = {}
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=True) if query else []
    except ValueError as exc:
        raise PositionSourceError(f"{uri!r}: {exc}") from None
    for k, v in pairs:
        if k in _FLOAT_OPTIONS:
            try:
                opts[k] = float(v)
            except ValueError:
                raise PositionSourceError(f"{uri!r}: {k}={v!r} is not a number") from None
        elif k in ("map", "cameras"):
            if not v:
                raise PositionSourceError(f"{uri!r}: {k}=: want a file")
            opts[f"{k}_file"] = v
        elif k == "yaw":
            if v not in YAW_VALUES:
                raise PositionSourceError(f"{uri!r}: yaw={v!r}: want 1 or 0 (on or off)")
            opts[k] = YAW_VALUES[v]
        else:
            raise PositionSourceError(f"{uri!r}: unknown option {k!r} ({', '.join(_OPTIONS)})")
    try:
        return TagsConfig(camera=camera, **opts)
    except ValueError as exc:
        raise PositionSourceError(f"{uri!r}: {exc}") from None


def _read(name: str, reader: Any) -> tuple[Path, Any]:
    """The config ``name`` (a path, or a name in the config folder) read by ``reader`` (a
    :mod:`protocols.vision` function of the parsed table); ConfigError naming the file and the key."""
    path = config_file(name) if name in _SHIPPED else resolve_config(name)
    data = load_toml(path).raw()
    try:
        return path, reader(data)
    except ValueError as exc:
        key, _, problem = str(exc).partition(": ")
        raise ConfigError(path, key, problem or str(exc)) from None


def load_tags_setup(cfg: TagsConfig) -> tuple[CameraModel, TagMap]:
    """The camera model and the tag map a :class:`TagsConfig` names (ConfigError naming file and key)."""
    _, cams = _read(cfg.cameras_file, camera_models)
    _, tags = _read(cfg.map_file, tag_map)
    return cams[cfg.camera], tags


@dataclass(frozen=True, slots=True)
class TagPose:
    """One frame's result: the drone's ``position`` [m, world], ``attitude`` (phi, theta, psi) [rad],
    per-axis ``sigma`` [m] (the model of the module docstring, without the floor), ``tags`` the map's tags
    used, ``reproj_px`` the RMS reprojection error, ``depth`` [m] the corners' mean depth."""

    position: tuple[float, float, float]
    attitude: tuple[float, float, float]
    sigma: tuple[float, float, float]
    tags: int
    reproj_px: float
    depth: float


@dataclass(frozen=True, slots=True)
class TagMiss:
    """A frame that gives no pose: ``reason`` one of :data:`TAG_REJECT_REASONS`; ``tags`` seen."""

    reason: str
    tags: int = 0
    unknown: int = 0


class TagLocator:
    """Detect a map's tags in a grey image and solve the drone's pose from them (pure: no thread, no clock)."""

    def __init__(self, camera: CameraModel, tags: TagMap, max_reproj: float = 2.0, max_tilt_deg: float = 35.0) -> None:
        import cv2  # noqa: PLC0415 - OpenCV loads only for a vision source

        self._cv2 = cv2
        self.camera = camera
        self.map = tags
        self.max_reproj = max_reproj
        self.max_tilt = math.radians(max_tilt_deg)
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, TAG_FAMILIES[tags.family]))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 4
        params.cornerRefinementMinAccuracy = 0.01
        self.detector = cv2.aruco.ArucoDetector(dictionary, params)
        self._corners = {t.id: t.corners(tags.size) for t in tags.tags}
        self._planar = len({t.z for t in tags.tags}) == 1
        self._K = camera.K
        self._dist = camera.dist
        self._f = math.sqrt(camera.fx * camera.fy)

    def detect(self, gray: NDArray[np.uint8]) -> tuple[list[tuple[int, NDArray[np.float64]]], int]:
        """The map's tags in ``gray``: [(id, 4x2 image corners)], and how many detections were not in the map."""
        corners, ids, _ = self.detector.detectMarkers(gray)
        found: list[tuple[int, NDArray[np.float64]]] = []
        unknown = 0
        if ids is None:
            return found, 0
        for c, i in zip(corners, ids.ravel(), strict=True):
            if int(i) in self._corners:
                found.append((int(i), np.asarray(c, dtype=np.float64).reshape(4, 2)))
            else:
                unknown += 1
        return found, unknown

    def locate(self, gray: NDArray[np.uint8]) -> TagPose | TagMiss:
        """The drone's pose from the tags in ``gray``, or why there is none."""
        found, unknown = self.detect(gray)
        if not found:
            return TagMiss("no_tags", 0, unknown)
        return self.solve(found, unknown)

    def solve(self, found: list[tuple[int, NDArray[np.float64]]], unknown: int = 0) -> TagPose | TagMiss:
        """The drone's pose from detected tags ``[(id, 4x2 image corners)]``."""
        cv2 = self._cv2
        n_tags = len(found)
        obj = np.vstack([self._corners[i] for i, _ in found])
        img = np.vstack([c for _, c in found])
        flags = cv2.SOLVEPNP_IPPE if self._planar else cv2.SOLVEPNP_SQPNP
        try:
            n_sol, rvecs, tvecs, _errs = cv2.solvePnPGeneric(obj, img, self._K, self._dist, flags=flags)
        except cv2.error:
            return TagMiss("reprojection", n_tags, unknown)
        best: tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None
        below = False
        for k in range(int(n_sol)):
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, self._K, self._dist, rvecs[k].copy(), tvecs[k].copy())
            R_cw, _ = cv2.Rodrigues(rvec)
            depth = obj @ R_cw.T + tvec.reshape(3)
            if np.any(depth[:, 2] <= 0.0):
                continue
            R_wc = R_cw.T
            t_wc = -R_wc @ tvec.reshape(3)
            if t_wc[2] <= float(obj[:, 2].min()):
                below = True
                continue
            R_wb, pos = self.camera.body_from_camera(R_wc, t_wc)
            if math.acos(max(-1.0, min(1.0, float(R_wb[2, 2])))) > self.max_tilt:
                continue
            proj, _ = cv2.projectPoints(obj, rvec, tvec, self._K, self._dist)
            rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
            if best is None or rms < best[0]:
                best = (rms, R_wb, pos, depth[:, 2])
        if best is None:
            return TagMiss("below_floor" if below else "tilt", n_tags, unknown)
        rms, R_wb, pos, depths = best
        if rms > self.max_reproj:
            return TagMiss("reprojection", n_tags, unknown)
        return TagPose((float(pos[0]), float(pos[1]), float(pos[2])), attitude_from_rotation(R_wb),
                       self.sigma_model(obj, rms, float(depths.mean())), n_tags, rms, float(depths.mean()))

    def sigma_model(self, obj: NDArray[np.float64], rms: float, d: float) -> tuple[float, float, float]:
        """The per-axis std [m] of a pose from the corners ``obj`` [m, world] at mean depth ``d`` [m] with
        RMS reprojection error ``rms`` [px] (module docstring)."""
        n = len(obj)
        s = max(PIXEL_NOISE_FLOOR_PX, rms * math.sqrt(2 * n / max(2 * n - 6, 1)))
        spread = 2.0 * float(np.sqrt(np.mean(np.sum((obj - obj.mean(axis=0)) ** 2, axis=1))))
        k = 2.0 / math.sqrt(n)
        xy = k * s * d / self._f * math.sqrt(1.0 + (d / spread) ** 4)
        z = k * s * d * d / (self._f * spread)
        return (xy, xy, z)


def _median(values: deque[float]) -> float | None:
    if not values:
        return None
    v = sorted(values)
    return v[len(v) // 2]


GROUND_FRAME_MAX_AGE_S = 1.0
"""[s] the pre-flight check on the ground: the camera's last decoded frame at most this old."""


class TagPositionSource(PositionSource):
    """Position fixes from the floor's tags in the bottom camera's video (see the module docstring)."""

    sees_on_ground = False  # on the ground the camera is centimetres above the tags: no whole tag in view

    def __init__(self, uri: str, **options: Any) -> None:
        super().__init__(uri)
        if options:
            raise PositionSourceError(f"{uri!r}: unexpected options {sorted(options)}")
        self.cfg = parse_tags_uri(uri)
        try:
            self.camera, self.map = load_tags_setup(self.cfg)
        except ConfigError as exc:
            raise PositionSourceError(f"{uri!r}: {exc}") from None
        self.locator = TagLocator(self.camera, self.map, self.cfg.max_reproj, self.cfg.max_tilt)
        self.stream = MocapStream(MocapConfig(sigma=self.cfg.sigma, max_age=self.cfg.max_age, clock="monotonic",
                                              gap=0.25, yaw=self.cfg.yaw))
        self.stream.rejected.update({r: 0 for r in TAG_REJECT_REASONS})
        self._lock = threading.Lock()
        self._fixes: deque[AcceptedFix] = deque(maxlen=256)
        self._feed: Any = None
        self._sub: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._open = False
        self.decoder: Any = None
        self.decoded = 0
        self._decoded_at: float | None = None  # [s, monotonic] when a frame last decoded
        self.decoder_resets = 0
        self._errors_in_a_row = 0
        self.decode_errors = 0
        self.waiting_keyframe = 0
        self.frames_skipped = 0
        self._last_number: int | None = None  # the last frame's number (PaVE frame_number)
        self.tags_seen = 0
        self.tags_seen_max = 0
        self.unknown_tags = 0
        self.last_pose: TagPose | None = None
        self._reproj: deque[float] = deque(maxlen=100)
        self._process_ms: deque[float] = deque(maxlen=100)

    def ground_check(self) -> tuple[bool, str]:
        """On the ground no whole tag is in view: the camera must stream and its frames decode, the last
        one at most GROUND_FRAME_MAX_AGE_S ago."""
        with self._lock:
            sub, decoded, at = self._sub, self.decoded, self._decoded_at
        if sub is None:
            return False, f"position source: {self.cfg.camera} camera not streaming (no video attached)"
        if decoded == 0 or at is None:
            return False, f"position source: no {self.cfg.camera} camera frame decoded yet"
        age = time.monotonic() - at
        if age > GROUND_FRAME_MAX_AGE_S:
            return False, (f"position source: last {self.cfg.camera} camera frame decoded {age:.1f} s ago "
                           f"> {GROUND_FRAME_MAX_AGE_S:g} s")
        return True, (f"position source: {self.cfg.camera} camera decodes ({decoded} frames); "
                      "tag fixes from the take-off on")

    # -- the video ---------------------------------------------------------------------------------
    def attach_video(self, feed: Any) -> None:
        """Take the bottom camera's frames from ``feed`` (a :class:`~flightctl.video.frames.VideoFeed`);
        decoding starts when the source is open (now, if it already is)."""
        with self._lock:
            if self._sub is not None:
                self._sub.close()
            self._feed = feed
            self._sub = feed.subscribe(maxlen=2, camera=self.cfg.camera)
        if self._open:
            self._start()

    def open(self) -> None:
        if self._open:
            return
        self._open = True
        if self._sub is not None:
            self._start()

    def close(self) -> None:
        self._open = False
        self._stop.set()
        sub = self._sub
        if sub is not None:
            sub.close()
        th, self._thread = self._thread, None
        if th is not None:
            th.join(timeout=2.0)

    def _decoder(self) -> Any:
        if self.decoder is None:
            from flightctl.video.decode import H264Decoder  # noqa: PLC0415 - PyAV loads with the video

            self.decoder = H264Decoder()
        return self.decoder

    def _start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._decoder()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(self._sub,), name="tags-position", daemon=True)
        self._thread.start()

    def _run(self, sub: Any) -> None:
        while not self._stop.is_set():
            frame = sub.get(timeout=0.1)
            if frame is None:
                if sub.closed:
                    return
                continue
            self.process(frame)

    def process(self, frame: Any) -> AcceptedFix | None:
        """One :class:`~flightctl.video.frames.CameraFrame`: decode, locate, offer (the thread's work).

        An empty frame is counted as a decode error and never handed to FFmpeg (an empty packet is its
        end of stream: nothing would decode after it); after a few errors in a row the decoder is made
        anew (it waits for the next keyframe either way)."""
        t0 = time.perf_counter()
        decoder = self._decoder()
        last, self._last_number = self._last_number, frame.number
        if last is not None and frame.number != last + 1:  # a frame the decoder did not see: a new start
            decoder.resync()
            with self._lock:
                self.frames_skipped += max(0, frame.number - last - 1)
        errors, waiting = decoder.errors, decoder.waiting
        images: list[Any] = []
        if not frame.data:
            errors -= 1
        else:
            try:
                images = decoder.decode(frame.data, frame.keyframe, "gray")
            except Exception:  # noqa: BLE001 - whatever a corrupt frame makes FFmpeg raise is counted, never fatal
                errors -= 1
        failed = decoder.errors - errors
        with self._lock:
            self.decode_errors += failed
            self.waiting_keyframe += decoder.waiting - waiting
            self.decoded += len(images)
            if images:
                self._decoded_at = time.monotonic()
        self._errors_in_a_row = self._errors_in_a_row + 1 if failed else 0
        if self._errors_in_a_row >= _DECODER_RESET_ERRORS:
            self.decoder, self._errors_in_a_row = None, 0
            self.decoder_resets += 1
        if not images:
            return None
        result = self.locator.locate(images[-1])
        elapsed_ms = (time.perf_counter() - t0) * 1e3
        recv, wall = time.monotonic(), time.time()
        with self._lock:
            self._process_ms.append(elapsed_ms)
            self.unknown_tags += result.unknown if isinstance(result, TagMiss) else 0
            self.tags_seen = result.tags
            self.tags_seen_max = max(self.tags_seen_max, result.tags)
            if isinstance(result, TagMiss):
                self.stream.reject(result.reason)
                return None
            self.last_pose = result
            self._reproj.append(result.reproj_px)
            floor = self.cfg.sigma
            sig = tuple(math.sqrt(s * s + floor * floor) for s in result.sigma)
            fix = PositionFix("TAGS", round((frame.t_local - self.cfg.latency) * 1e6), result.position,
                              (sig[0], sig[1], sig[2]), 0, result.attitude[2])
            acc = self.stream.offer(fix, recv, wall)
            if acc is not None:
                self._fixes.append(acc)
            return acc

    # -- the contract ------------------------------------------------------------------------------
    def _poll(self) -> list[AcceptedFix]:
        with self._lock:
            out = list(self._fixes)
            self._fixes.clear()
        return out

    def health(self) -> dict[str, Any]:
        sub = self._sub
        with self._lock:
            h = self.stream.health(time.monotonic())
            reproj, proc = _median(self._reproj), _median(self._process_ms)
            extra = {
                "video": sub is not None,
                "frames": sub.received if sub is not None else 0,
                "frames_dropped": sub.dropped if sub is not None else 0,
                "decoded": self.decoded,
                "decode_errors": self.decode_errors,
                "waiting_keyframe": self.waiting_keyframe,
                "frames_skipped": self.frames_skipped,
                "decoder_resets": self.decoder_resets,
                "tags_seen": self.tags_seen,
                "tags_seen_max": self.tags_seen_max,
                "unknown_tags": self.unknown_tags,
                "reproj_px_p50": None if reproj is None else round(reproj, 3),
                "process_ms_p50": None if proc is None else round(proc, 2),
            }
        return {"uri": self.uri, **h, **extra}


__all__ = ["DEFAULT_LATENCY_S", "GROUND_FRAME_MAX_AGE_S", "TAG_REJECT_REASONS", "TagLocator", "TagMiss", "TagPose",
           "TagPositionSource", "TagsConfig", "load_tags_setup", "parse_tags_uri"]
