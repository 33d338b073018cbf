"""``tags://bottom``: the drone's pose from the floor's tags, judged on images rendered at known poses (the
SITL's renderer, :mod:`sitl.camera.render`), straight and through the real chain (render -> libx264 encode
with PyAV -> the link's VideoFeed -> the source's thread: H264Decoder, cv2.aruco, solvePnP)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from helpers import wait_until

from flightctl.position import PositionSourceError, open_position
from flightctl.position.tags import DEFAULT_LATENCY_S, TagMiss, TagPose, TagPositionSource, parse_tags_uri
from flightctl.video.frames import CameraFrame, VideoFeed
from sitl.camera.render import Scene

Pose = tuple[tuple[float, float, float], tuple[float, float, float]]


@pytest.fixture(scope="module")
def source() -> TagPositionSource:
    src = open_position("tags://bottom")
    assert isinstance(src, TagPositionSource)
    return src


@pytest.fixture(scope="module")
def scene(source: TagPositionSource) -> Scene:
    return Scene(source.map)


def _gray(scene: Scene, src: TagPositionSource, pose: Pose) -> np.ndarray:
    return cv2.cvtColor(scene.render(src.camera, *pose), cv2.COLOR_BGR2GRAY)


class Encoder:
    """libx264 through PyAV, as the drone's encoder: Annex B access units, a keyframe every ``gop``."""

    def __init__(self, width: int, height: int, gop: int = 15) -> None:
        self.ctx = av.CodecContext.create("libx264", "w")
        self.ctx.width, self.ctx.height, self.ctx.pix_fmt = width, height, "yuv420p"
        self.ctx.time_base = Fraction(1, 30)
        self.ctx.framerate = Fraction(30)
        self.ctx.gop_size = gop
        self.ctx.options = {"preset": "ultrafast", "tune": "zerolatency", "crf": "20"}
        self.n = 0

    def encode(self, bgr: np.ndarray) -> list[tuple[bytes, bool]]:
        frame = av.VideoFrame.from_ndarray(bgr, format="bgr24").reformat(format="yuv420p")
        frame.pts = self.n
        self.n += 1
        return [(bytes(p), bool(p.is_keyframe)) for p in self.ctx.encode(frame)]


def _frame(data: bytes, keyframe: bool, number: int, t: float | None = None) -> CameraFrame:
    t = time.monotonic() if t is None else t
    return CameraFrame("bottom", t, time.time(), number * 33, number, keyframe, data)


# ---- the URI and the files


def test_uri_options() -> None:
    cfg = parse_tags_uri("tags://bottom?sigma=0.01&latency=0.1&max_age=0.4&max_reproj=3&max_tilt=20&yaw=0")
    got = (cfg.sigma, cfg.latency, cfg.max_age, cfg.max_reproj, cfg.max_tilt, cfg.yaw)
    assert got == (0.01, 0.1, 0.4, 3, 20, False)
    d = parse_tags_uri("tags://bottom")
    assert d.latency == DEFAULT_LATENCY_S == 0.075 and d.yaw and d.map_file == "tags.toml"


@pytest.mark.parametrize(("uri", "match"), [
    ("tags://front", "only the bottom camera"), ("tags://bottom?foo=1", "unknown option 'foo'"),
    ("tags://bottom?sigma=x", "sigma='x' is not a number"), ("tags://bottom?sigma=-1", "sigma=-1.0"),
    ("tags://bottom?yaw=2", "yaw='2'"), ("tags://bottom?latency=0.5", "max_age=0.3: want more than the latency"),
    ("tags://bottom?map=/nonexistent/t.toml", "no such config"),
])
def test_bad_uris_are_refused(uri: str, match: str) -> None:
    with pytest.raises(PositionSourceError, match=match):
        open_position(uri)


def test_a_bad_map_file_is_named_with_its_key(tmp_path: Path) -> None:
    bad = tmp_path / "floor.toml"
    bad.write_text('[map]\nfamily = "apriltag_36h11"\nsize = 0.16\n[[grid]]\nfirst_id = 0\nnx = 0\nny = 2\n'
                   "x0 = 0.0\ny0 = 0.0\nspacing = 0.5\n")
    with pytest.raises(PositionSourceError, match=rf"{bad}: grid\[0\]\.nx: 0 is outside"):
        open_position(f"tags://bottom?map={bad}")
    good = tmp_path / "one.toml"
    good.write_text('[map]\nfamily = "aruco_4x4_50"\nsize = 0.2\n[[tag]]\nid = 7\nx = 1.0\ny = 2.0\nyaw = 90\n')
    src = open_position(f"tags://bottom?map={good}")
    assert isinstance(src, TagPositionSource) and src.map.family == "aruco_4x4_50" and src.map.tags[0].id == 7


_MAP = '[map]\nfamily = "apriltag_36h11"\nsize = 0.16\n'
_ONE_TAG = '[[tag]]\nid = 1\nx = 0.0\ny = 0.0\n'


@pytest.mark.parametrize(("text", "match"), [
    ("tag = 5\n" + _MAP, r"tag: want \[\[tag\]\] tables"),
    ("tag = [1, 2]\n" + _MAP, r"tag\[0\]: want a \[\[tag\]\] table"),
    ('grid = "x"\n' + _MAP, r"grid: want \[\[grid\]\] tables"),
    (_MAP + "[tag]\nid = 3\nx = 0.0\ny = 0.0\n", r"tag: want \[\[tag\]\] tables"),
    ('[map]\nfamily = ["apriltag_36h11"]\nsize = 0.16\n' + _ONE_TAG, r"map\.family: \['apriltag_36h11'\]: want one of"),
    (_MAP + "[[tag]]\nid = 1.7\nx = 0.0\ny = 0.0\n", r"tag\[0\]\.id: 1\.7 is not a whole number"),
    (_MAP + "[[grid]]\nfirst_id = 0\nnx = 2.5\nny = 2\nx0 = 0.0\ny0 = 0.0\nspacing = 0.5\n",
     r"grid\[0\]\.nx: 2\.5 is not a whole number"),
])
def test_a_map_of_the_wrong_shape_is_named_with_its_key(tmp_path: Path, text: str, match: str) -> None:
    # not a traceback, nor a tag id 1.7 taken for 1: the file and the key, like any bad value
    bad = tmp_path / "floor.toml"
    bad.write_text(text)
    with pytest.raises(PositionSourceError, match=rf"{bad}: {match}"):
        open_position(f"tags://bottom?map={bad}")


# ---- poses from rendered images

POSES: dict[str, Pose] = {
    "hover_1m_over_the_grid": ((0.25, 0.25, 1.0), (0.0, 0.0, 0.0)),
    "tilted": ((0.6, 0.1, 1.0), (0.12, -0.15, 0.3)),
    "yawed": ((1.2, 0.8, 1.0), (0.0, 0.0, 2.4)),
    "yawed_backwards": ((-0.3, 1.1, 1.2), (0.05, 0.0, -3.0)),
    "low_0.5m_over_a_tag": ((0.5, 0.5, 0.5), (0.0, 0.0, 0.4)),
    "high_2m": ((0.75, 0.75, 2.0), (0.03, -0.04, -1.2)),
}


@pytest.mark.parametrize("name", list(POSES))
def test_pose_from_a_rendered_image(name: str, source: TagPositionSource, scene: Scene) -> None:
    pose = POSES[name]
    r = source.locator.locate(_gray(scene, source, pose))
    assert isinstance(r, TagPose), r
    err = np.array(r.position) - pose[0]
    assert np.abs(err).max() < 0.02, err
    yaw_err = math.remainder(r.attitude[2] - pose[1][2], math.tau)
    assert abs(math.degrees(yaw_err)) < 1.0
    assert abs(math.degrees(r.attitude[0] - pose[1][0])) < 3.0 and abs(math.degrees(r.attitude[1] - pose[1][1])) < 3.0
    assert r.tags >= 1 and r.reproj_px < 1.0 and r.depth == pytest.approx(pose[0][2], abs=0.1)
    # the std model: positive, larger when fewer tags are seen further away, and not far below the error
    assert all(0.0 < s < 0.05 for s in r.sigma) and np.abs(err[:2]).max() < 4 * r.sigma[0] + 0.003


def test_the_std_grows_with_the_height(source: TagPositionSource, scene: Scene) -> None:
    one = source.locator.locate(_gray(scene, source, ((0.5, 0.5, 0.5), (0.0, 0.0, 0.0))))
    many = source.locator.locate(_gray(scene, source, ((0.75, 0.75, 2.0), (0.0, 0.0, 0.0))))
    assert isinstance(one, TagPose) and isinstance(many, TagPose) and one.tags < many.tags
    # one tag close by: the tilt it gives is poor (xy), its size good (z); many far ones: the other way round
    assert one.sigma[2] < one.sigma[0] and many.sigma[0] < one.sigma[0]


def test_outside_the_map_there_is_no_pose(source: TagPositionSource, scene: Scene) -> None:
    r = source.locator.locate(_gray(scene, source, ((4.0, 4.0, 1.0), (0.0, 0.0, 0.0))))
    assert r == TagMiss("no_tags", 0, 0)


def test_gates_tilt_and_reprojection(scene: Scene) -> None:
    tight = TagPositionSource("tags://bottom?max_tilt=10")
    assert tight.locator.locate(_gray(scene, tight, ((0.5, 0.5, 1.0), (0.3, 0.0, 0.0)))).reason == "tilt"  # type: ignore[union-attr]
    level = tight.locator.locate(_gray(scene, tight, ((0.5, 0.5, 1.0), (0.05, 0.0, 0.0))))
    assert isinstance(level, TagPose)
    strict = TagPositionSource("tags://bottom?max_reproj=0.01")
    assert strict.locator.locate(_gray(scene, strict, ((0.5, 0.5, 1.0), (0.0, 0.0, 0.0)))).reason == "reprojection"  # type: ignore[union-attr]


# ---- the real chain: render -> H.264 -> VideoFeed -> the source's thread


def _flight(scene: Scene, src: TagPositionSource, n: int) -> Iterator[Pose]:
    for k in range(n):  # a slow drift and turn 1 m over the grid
        yield (0.2 + 0.01 * k, 0.3 - 0.005 * k, 1.0 + 0.002 * k), (0.02, -0.03, 0.5 + 0.01 * k)


def test_fixes_through_h264_and_the_video_feed(scene: Scene) -> None:
    src = TagPositionSource("tags://bottom?latency=0.05")
    feed = VideoFeed()
    enc = Encoder(src.camera.width, src.camera.height)
    src.attach_video(feed)
    src.open()
    sent: list[tuple[CameraFrame, Pose]] = []
    try:
        for k, pose in enumerate(_flight(scene, src, 30)):
            for data, key in enc.encode(scene.render(src.camera, *pose)):
                f = _frame(data, key, k)
                sent.append((f, pose))
                feed.publish(f)
                # one frame at a time (the feed keeps two): all are located, none dropped
                wait_until(lambda: src.health()["received"] >= len(sent), 5.0, f"frame {k} located")
        fixes = src.poll()
        h = src.health()
    finally:
        src.close()
    assert src._thread is None
    assert len(sent) >= 25 and sent[0][0].keyframe
    assert len(fixes) == len(sent) == h["accepted"] == h["decoded"] == h["frames"]
    by_time = {round(f.t_local - 0.05, 6): p for f, p in sent}
    for fix in fixes:
        pose = by_time[round(fix.t_local, 6)]  # the frame's arrival minus the latency, exactly
        err = np.abs(np.array(fix.position) - pose[0])
        # 2 cm, or the fix's own std where a single tag's tilt leaves more (2.3 cm from one tag at 1 m)
        assert err[2] < 0.02 and err[:2].max() < max(0.02, fix.sigma[0]), (fix.position, pose[0], fix.sigma)
        assert fix.yaw is not None and abs(math.degrees(math.remainder(fix.yaw - pose[1][2], math.tau))) < 1.0
        assert 0.05 <= fix.age < 0.3 and fix.kind == "TAGS"
        assert all(0.005 <= s < 0.05 for s in fix.sigma)  # never below the floor (sigma=0.005)
    assert h["frames_dropped"] == 0 and h["decode_errors"] == 0 and h["tags_seen"] >= 1
    assert h["rejected"]["no_tags"] == 0 and h["video"] and h["clock"] == "monotonic"
    assert h["reproj_px_p50"] is not None and h["reproj_px_p50"] < 1.0 and h["process_ms_p50"] > 0.0


def test_no_tags_corrupt_frames_and_drops_are_counted(scene: Scene) -> None:
    src = TagPositionSource("tags://bottom?yaw=0")
    dec_src = TagPositionSource("tags://bottom")
    enc = Encoder(src.camera.width, src.camera.height, gop=5)
    frames = []
    for k in range(10):  # out of the map (no tags) for 5 frames, then over it
        pos = (4.0, 4.0, 1.0) if k < 5 else (0.25, 0.25, 1.0)
        frames += [_frame(d, key, k) for d, key in enc.encode(scene.render(src.camera, pos, (0.0, 0.0, 0.0)))]
    assert frames[0].keyframe and frames[5].keyframe
    out = [src.process(f) for f in frames]
    assert out[:5] == [None] * 5 and all(o is not None and o.yaw is None for o in out[5:])
    h = src.health()
    assert h["rejected"]["no_tags"] == 5 and h["accepted"] == 5 and h["tags_seen"] >= 1
    # garbage and an empty frame: counted as decode errors, no fix, no exception
    rng = np.random.default_rng(0)
    for n, d in enumerate([b"\x00\x00\x00\x01\x65" + rng.bytes(3000), b"", rng.bytes(500)]):
        assert dec_src.process(_frame(d, True, 90 + n)) is None
    h2 = dec_src.health()
    assert h2["decode_errors"] == 3 and h2["accepted"] == 0
    # a truncated keyframe: FFmpeg conceals the missing part (grey); what is left gives a good pose or none
    cut = dec_src.process(_frame(frames[5].data[: len(frames[5].data) // 3], True, 95))
    assert cut is None or np.abs(np.array(cut.position) - (0.25, 0.25, 1.0)).max() < 0.02
    # and a good keyframe after them decodes again (the empty frame never reached FFmpeg: its end of stream)
    fix = dec_src.process(_frame(frames[5].data, True, 100))
    assert fix is not None and np.abs(np.array(fix.position) - (0.25, 0.25, 1.0)).max() < 0.02
    # frames that come faster than they are taken: the feed keeps the newest two, the rest are counted
    feed = VideoFeed()
    src.attach_video(feed)  # not open: nothing takes them
    for f in frames:
        feed.publish(f)
    assert src.health()["frames_dropped"] == len(frames) - 2 and src.health()["frames"] == len(frames)
    src.close()


def test_a_frame_lost_before_the_decoder_stops_the_fixes_until_the_next_keyframe(scene: Scene) -> None:
    # the SITL camera's stream (its encoder), flying +x at 0.3 m/s, a keyframe every 10 frames; frame 3 never
    # reaches the decoder (a subscription that fell behind, a gap in the drone's numbering): the P-frames after
    # it decode against a reference that is gone, into pictures FFmpeg does not flag (tags are still found in
    # them, centimetres off), so no fix is taken from them until the next keyframe
    from sitl.camera.encoder import H264Encoder

    src = TagPositionSource("tags://bottom?yaw=0&max_age=10")
    enc = H264Encoder(gop=10)
    frames = []
    for k in range(15):
        au = enc.encode(scene.render(src.camera, (0.5 + 0.3 * k / 30, 0.25, 1.0), (0.0, 0.0, 0.0)))
        frames.append(_frame(au.payload, au.keyframe, k))
    assert frames[0].keyframe and frames[10].keyframe and not any(f.keyframe for f in frames[1:10])
    out = {f.number: src.process(f) for f in frames if f.number != 3}
    assert all(out[n] is not None for n in (0, 1, 2, 10, 11))
    assert all(out[n] is None for n in range(4, 10)), [n for n in range(4, 10) if out[n] is not None]
    h = src.health()
    assert h["frames_skipped"] == 1 and h["waiting_keyframe"] == 6


def test_the_decoder_is_made_anew_after_errors_in_a_row(scene: Scene) -> None:
    src = TagPositionSource("tags://bottom")
    rng = np.random.default_rng(1)
    for n in range(5):
        assert src.process(_frame(b"\x00\x00\x00\x01\x65" + rng.bytes(2000), True, n)) is None
    h = src.health()
    assert h["decode_errors"] == 5 and h["decoder_resets"] == 1
    enc = Encoder(src.camera.width, src.camera.height)
    (data, key), = enc.encode(scene.render(src.camera, (0.25, 0.25, 1.0), (0.0, 0.0, 0.0)))
    assert key and src.process(_frame(data, key, 9)) is not None


def test_the_preflight_check_on_the_ground_waits_for_the_camera_not_for_a_tag(scene: Scene) -> None:
    """On the ground the bottom camera is centimetres above the tags (no whole tag in view): fly's pre-flight
    position check passes once the camera's frames decode, and refuses while the camera is silent."""
    from types import SimpleNamespace

    from flightctl.fly import _position_check

    src = TagPositionSource("tags://bottom")
    check = _position_check(src, SimpleNamespace(fusion=None))  # type: ignore[arg-type]
    ok, why = check()
    assert not ok and "not streaming" in why
    feed = VideoFeed()
    src.attach_video(feed)
    ok, why = check()
    assert not ok and "no bottom camera frame decoded" in why
    enc = Encoder(src.camera.width, src.camera.height)
    src.open()
    try:
        for k in range(3):  # standing on the floor: 5 cm above it, a tag's corner at most in view
            for data, key in enc.encode(scene.render(src.camera, (0.25, 0.25, 0.05), (0.0, 0.0, 0.0))):
                feed.publish(_frame(data, key, k))
        wait_until(lambda: src.health()["decoded"] >= 1, 5.0, "a frame decoded")
        ok, why = check()
    finally:
        src.close()
    assert src.health()["accepted"] == 0
    assert ok and "camera decodes" in why and "take-off" in why
    # in the air (a ground station's mission start) the camera decoding is not enough: no fix, no start
    in_air = _position_check(src, SimpleNamespace(fusion=None), on_ground=lambda: False)  # type: ignore[arg-type]
    ok, why = in_air()
    assert not ok and "no fix" in why
    # a camera that stopped: its last frame decoded long ago
    src._decoded_at = time.monotonic() - 5.0
    ok, why = check()
    assert not ok and "decoded 5.0 s ago" in why
