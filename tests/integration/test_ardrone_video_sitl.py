"""The ardrone:// link's video against the SITL drone's own video port, over real TCP and UDP on 127.0.0.1:
rendered cameras, H.264 in PaVE frames, ``video:video_channel`` honoured, faults on demand; and ``fly
--video`` end to end (the feed to the log, the counts in the JSON, the refusals).

Every server binds ephemeral ports on 127.0.0.1 and is stopped after its test; waits are bounded
(``wait_until``); no test asserts a duration.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from helpers import ardrone_uri, run_until, sitl_drone_process

from flightctl.config import ConfigError
from flightctl.fly import run_fly
from flightctl.links.ardrone import ArdroneTransport
from flightctl.links.base import LinkError
from flightctl.video.decode import H264Decoder
from flightctl.video.frames import CameraFrame
from sitl.server import ArdroneServer

pytestmark = pytest.mark.skipif(not hasattr(ArdroneServer, "video_address"),
                                reason="the SITL's video port (ArdroneServer(video=True)) is not there yet")


@contextlib.contextmanager
def video_drone(**options: Any) -> Iterator[ArdroneServer]:
    """The SITL AR.Drone with its video port, on free ports of 127.0.0.1, stopped after the block."""
    srv = ArdroneServer(host="127.0.0.1", at_port=0, navdata_port=0, seed=2, video=True, video_port=0, **options)
    srv.start()
    try:
        yield srv
    finally:
        srv.stop(timeout=3)


def video_uri(srv: ArdroneServer, camera: str) -> str:
    return ardrone_uri(srv, f"&video={camera}&video_port={srv.video_address[1]}")


def keep_link_alive(lk: ArdroneTransport, until: Any, what: str, seconds: float = 8.0) -> None:
    """Read and send hover (the loop's part: the CONFIG handshakes and the watchdog) until ``until()``."""
    run_until(lk, seconds, lambda _s: bool(until()), what)


def test_the_sitls_stream_is_received_counted_and_decodes() -> None:
    with video_drone() as drone, ArdroneTransport(video_uri(drone, "bottom")) as lk:
        assert lk.video is not None
        sub = lk.video.subscribe(maxlen=500)
        keep_link_alive(lk, lambda: (lk.health().video or {}).get("frames", 0) >= 30, "30 frames of the SITL")
        frames: list[CameraFrame] = sub.drain()
        v = lk.health().video
        assert v is not None
        sent = drone.video.stats
    assert frames and all(f.camera == "bottom" for f in frames)
    assert frames[0].keyframe  # a new connection starts at an IDR
    assert [f.number for f in frames] == sorted(f.number for f in frames)
    assert v["frames"] >= len(frames) >= 30 and v["bytes"] >= sum(len(f.data) for f in frames)
    assert v["garbage"] == 0 and v["resyncs"] == 0 and v["truncated"] == 0 and v["reconnects"] == 0
    assert v["frames"] <= sent["frames_sent"]
    dec = H264Decoder()
    images = [img for f in frames for img in dec.decode(f.data, f.keyframe)]
    assert dec.errors == 0 and images and images[0].shape == (360, 640)


def test_a_channel_switch_by_at_config_changes_the_frames_camera() -> None:
    with video_drone() as drone, ArdroneTransport(video_uri(drone, "front")) as lk:
        assert lk.video is not None
        sub = lk.video.subscribe(maxlen=1000)
        keep_link_alive(lk, lambda: (lk.health().video or {}).get("frames", 0) >= 5, "front frames")
        lk.select_camera("bottom")
        got: list[CameraFrame] = []
        keep_link_alive(lk, lambda: got.extend(sub.drain()) or sum(f.camera == "bottom" for f in got) >= 10,
                        "10 frames named bottom after the switch")
        events = lk.drain_events()
    cams = [f.camera for f in got]
    first = cams.index("bottom")
    assert set(cams[:first]) <= {"front"} and set(cams[first:]) == {"bottom"}  # switched once, for good
    assert got[first].keyframe  # at the IDR the SITL's encoder restarts with on the new camera
    assert any(k == "video" and "bottom" in d for k, d in events)


@pytest.mark.parametrize("faults", ["long_headers,garbage_start", "truncate=20", "partial_header"])
def test_faults_are_counted_and_survived(faults: str) -> None:
    with video_drone(video_faults=faults) as drone, ArdroneTransport(video_uri(drone, "bottom")) as lk:
        def enough() -> bool:
            v = lk.health().video or {}
            if "truncate" in faults:
                return v.get("truncated", 0) >= 1 and v.get("reconnects", 0) >= 1 and v.get("frames", 0) >= 40
            return v.get("frames", 0) >= 20
        keep_link_alive(lk, enough, f"frames through the faults {faults}")
        v = lk.health().video
    assert v is not None
    if "long_headers" in faults:
        assert v["long_headers"] == v["frames"]
    if "garbage_start" in faults or "partial_header" in faults:
        assert v["garbage"] > 0 and v["resyncs"] >= 1
    if "truncate" in faults:
        assert v["truncated"] >= 1 and v["drops"] >= 1


# ---- fly --video

MISSION = '[mission]\nname = "video-hover"\n[[leg]]\nx = 0.0\ny = 0.0\nz = 1.0\nhold_s = 1.0\n'


def test_fly_with_video_reports_the_counts_and_logs_the_frames(tmp_path: Path) -> None:
    m = tmp_path / "m.toml"
    m.write_text(MISSION)
    with video_drone() as drone:
        doc = run_fly(video_uri(drone, "off"), m, video="bottom", install_signals=False, max_duration=30.0,
                      log=tmp_path / "f.mcap")
    assert doc["final_state"] == "LANDED"
    v = doc["link_health"]["video"]
    assert v["camera"] == "bottom" and v["frames"] > 10 and v["truncated"] == 0
    assert any(e["kind"] == "video" for e in doc["events"])


def test_fly_video_on_a_link_without_video_is_refused_naming_it() -> None:
    with pytest.raises(LinkError, match=r"inproc:// link has no video"):
        run_fly("inproc://", None, video="front", install_signals=False, max_duration=1.0)


def test_tags_bottom_with_video_front_is_refused() -> None:
    with pytest.raises(ConfigError, match="one camera at a time"):
        run_fly("inproc://", None, video="front", position="tags://bottom", install_signals=False, max_duration=1.0)


def test_the_command_lines_sitl_file_sets_the_video_gop(tmp_path: Path) -> None:
    # `python -m sitl.server --sitl FILE --video`: FILE's [video] table (gop 5 here) is the stream's, not the
    # shipped sitl.toml's (30)
    cfg = tmp_path / "sitl.toml"
    cfg.write_text("[video]\ngop = 5\n")
    with sitl_drone_process("--at-port", "0", "--navdata-port", "0", "--video", "--video-port", "0",
                            "--sitl", str(cfg)) as (_, line):
        ports = re.search(r"AT (\d+) navdata (\d+).*video on TCP (\d+)", line)
        assert ports is not None, line
        at, nav, video = ports.groups()
        with ArdroneTransport(f"ardrone://127.0.0.1?at={at}&navdata={nav}&video=bottom&video_port={video}") as lk:
            assert lk.video is not None
            sub = lk.video.subscribe(maxlen=500)
            keep_link_alive(lk, lambda: (lk.health().video or {}).get("frames", 0) >= 16, "16 frames")
            frames: list[CameraFrame] = sub.drain()
    keys = [f.number for f in frames if f.keyframe]
    assert len(keys) >= 2, [(f.number, f.keyframe) for f in frames]
    assert {b - a for a, b in zip(keys, keys[1:], strict=False)} == {5}, keys
