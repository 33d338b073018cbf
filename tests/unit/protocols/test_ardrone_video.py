"""The PaVE video codec of the AR.Drone 2.0, sans-IO: frames from TCP bytes in any split, with what
the Python AR.Drone libraries trip on (garbage before a header, 68-byte headers, advertisements, a
frame cut by a reconnect) handled and counted; fuzzed, it raises nothing."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.ardrone.video import (
    HEADER_SIZE,
    MAX_PAYLOAD,
    FrameType,
    PaveHeader,
    PaveParser,
    VideoError,
    decode_header,
    encode_frame,
    encode_header,
)


def frames(n: int, size: int = 300, header_size: int = HEADER_SIZE) -> list[bytes]:
    return [encode_frame(bytes([k % 251]) * (size + k), k, 33 * k, FrameType.IDR if k % 15 == 0 else FrameType.P,
                         header_size=header_size) for k in range(n)]


def parse(chunks: list[bytes], parser: PaveParser | None = None) -> tuple[list, PaveParser]:
    p = parser or PaveParser()
    out = [f for c in chunks for f in p.feed(c)]
    return out, p


def test_a_header_round_trips_field_by_field() -> None:
    h = PaveHeader(2, 4, 64, 1234, 640, 368, 640, 360, 77, 123456, 1, 0, FrameType.IDR, 0, (5 << 32) + 9, 3,
                   2, 1, 14, 8, 1234)
    raw = encode_header(h)
    assert len(raw) == 64 and raw[:4] == b"PaVE"
    assert decode_header(raw) == h
    assert decode_header(raw).is_keyframe


def test_frames_come_out_whole_whatever_the_reads() -> None:
    wire = b"".join(frames(20))
    for size in (1, 7, 63, 64, 65, 1000, len(wire)):
        out, p = parse([wire[i:i + size] for i in range(0, len(wire), size)])
        assert [f.header.frame_number for f in out] == list(range(20))
        assert all(f.payload == bytes([k % 251]) * (300 + k) for k, f in enumerate(out))
        assert p.stats.garbage == 0 and p.stats.resyncs == 0 and p.buffered == 0


def test_garbage_before_a_header_and_between_frames_is_skipped_and_counted() -> None:
    a, b = frames(2)
    out, p = parse([b"\x00\x01Pa", b"Vx junk", a, b"garbage!", b])
    assert [f.header.frame_number for f in out] == [0, 1]
    assert p.stats.garbage == len(b"\x00\x01PaVx junk") + len(b"garbage!")
    assert p.stats.resyncs >= 1


def test_a_68_byte_header_is_read_and_its_padding_skipped() -> None:
    out, p = parse(frames(3, header_size=68))
    assert [len(f.payload) for f in out] == [300, 301, 302] and p.stats.long_headers == 3


def test_a_frame_cut_by_a_reconnect_is_dropped_and_the_next_stream_parses() -> None:
    a, b, c = frames(3)
    p = PaveParser()
    got = list(p.feed(a + b[: len(b) // 2]))
    p.reset()  # the TCP connection dropped mid-frame
    got += list(p.feed(c))
    assert [f.header.frame_number for f in got] == [0, 2]
    assert p.stats.truncated == 1 and p.stats.gaps == 1


def test_an_advertisement_has_no_payload_and_is_counted() -> None:
    adv = encode_header(PaveHeader(2, 4, 64, 5000, 640, 368, 640, 360, 1, 0, control=1))
    out, p = parse([adv + frames(1)[0]])
    assert len(out) == 1 and p.stats.advertisements == 1


def test_a_corrupt_header_resyncs_on_the_next_frame() -> None:
    bad = bytearray(frames(1)[0])
    bad[8:12] = (MAX_PAYLOAD + 1).to_bytes(4, "little")  # an impossible payload size
    out, p = parse([bytes(bad) + frames(2)[1]])
    assert [f.header.frame_number for f in out] == [1] and p.stats.resyncs >= 1


def test_a_header_whose_size_lies_is_found_out_at_the_next_header() -> None:
    # frame 10 claims 500 kB of payload though it has 310 bytes: the frames after it must come out as they
    # arrive (not held back until 500 kB came, then handed out as one bogus frame), the lie counted
    fs = frames(40)
    bad = bytearray(fs[10])
    bad[8:12] = (500_000).to_bytes(4, "little")
    p = PaveParser()
    out = []
    for k, f in enumerate([*fs[:10], bytes(bad), *fs[11:]]):
        got = list(p.feed(f))
        out += got
        if k >= 11:  # each frame is out as soon as it has arrived
            assert out[-1].header.frame_number == k, (k, [g.header.frame_number for g in got])
    assert [f.header.frame_number for f in out] == [*range(10), *range(11, 40)]
    assert p.stats.resyncs == 1 and p.stats.bad_sizes == 1 and p.buffered < 1000
    assert all(len(f.payload) < 1000 for f in out)


def test_memory_is_bounded_by_one_frame() -> None:
    p = PaveParser()
    for _ in range(200):
        list(p.feed(b"no header here " * 100))
    assert p.buffered <= 3


def test_misuse_is_a_video_error() -> None:
    with pytest.raises(VideoError):
        list(PaveParser().feed("PaVE"))  # type: ignore[arg-type]
    with pytest.raises(VideoError):
        decode_header(b"PaVE")


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=30))
def test_fuzz_arbitrary_bytes_never_raise(chunks: list[bytes]) -> None:
    out, p = parse(chunks)
    assert p.buffered <= HEADER_SIZE + MAX_PAYLOAD + 1024
    assert p.stats.frames == len(out)


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_fuzz_frames_in_random_splits_with_noise_between(data: st.DataObject) -> None:
    wire_frames = frames(data.draw(st.integers(1, 8)), size=data.draw(st.integers(0, 500)))
    noise = [data.draw(st.binary(max_size=20).filter(lambda b: b"P" not in b)) for _ in wire_frames]
    wire = b"".join(n + f for n, f in zip(noise, wire_frames, strict=True))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(wire)), max_size=20)))
    chunks = [wire[i:j] for i, j in zip([0, *cuts], [*cuts, len(wire)], strict=True)]
    out, p = parse(chunks)
    assert [f.header.frame_number for f in out] == list(range(len(wire_frames)))
    assert p.stats.garbage == sum(len(n) for n in noise)


# ---- the stream's AT*CONFIGs (protocols.ardrone.at)


def test_the_video_configs_are_the_sdks_keys_and_values_in_its_order() -> None:
    from protocols.ardrone.at import Config, video_channel_config, video_config

    assert video_config("bottom") == [("video:video_codec", "129"), ("video:codec_fps", "30"),
                                      ("video:bitrate_ctrl_mode", "1"), ("video:bitrate", "1000"),
                                      ("video:video_channel", "1")]
    assert video_config("front", "h264_720p", 15, 250)[0] == ("video:video_codec", "131")
    assert video_channel_config("front") == ("video:video_channel", "0")
    assert Config(5, *video_channel_config("bottom")).encode() == b'AT*CONFIG=5,"video:video_channel","1"\r'


@pytest.mark.parametrize(("kw", "match"), [
    ({"camera": "side"}, "camera 'side'"), ({"camera": "front", "codec": "mjpeg"}, "codec 'mjpeg'"),
    ({"camera": "front", "fps": 60}, r"fps 60: want an integer in \[15, 30\]"),
    ({"camera": "front", "fps": True}, "fps True"),
    ({"camera": "front", "bitrate_kbps": 5000}, r"bitrate 5000 kbit/s: want an integer in \[250, 4000\]"),
])
def test_a_video_config_out_of_range_is_refused_naming_it(kw: dict, match: str) -> None:
    from protocols.ardrone.at import video_config

    with pytest.raises(ValueError, match=match):
        video_config(**kw)
