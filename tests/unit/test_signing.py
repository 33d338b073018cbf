"""flightctl/signing.py: the key file and the timestamp file of MAVLink signing, on a real file system."""

import os
import time

import pytest

from flightctl.signing import (
    key_file_warning,
    load_key,
    load_state,
    save_key,
    save_state,
    state_path,
    wall_timestamp,
)
from protocols.mavlink_signing import SigningKeyError, SigningState, signing_timestamp

KEY = bytes(range(1, 33))


def test_load_key_hex_and_raw(tmp_path):
    hexfile = tmp_path / "k.hex"
    hexfile.write_text(KEY.hex().upper() + "\n")
    assert load_key(hexfile) == KEY
    (tmp_path / "k0x").write_text("0x" + KEY.hex())
    assert load_key(tmp_path / "k0x") == KEY
    raw = tmp_path / "k.bin"
    raw.write_bytes(KEY)
    assert load_key(str(raw)) == KEY
    (tmp_path / "short").write_bytes(os.urandom(31))
    with pytest.raises(SigningKeyError, match="short"):
        load_key(tmp_path / "short")
    with pytest.raises(SigningKeyError, match="cannot read MAVLink key file .*missing"):
        load_key(tmp_path / "missing")


def test_save_key_round_trip_private(tmp_path):
    path = tmp_path / "key"
    save_key(path, KEY)
    assert path.read_bytes() == KEY.hex().encode() + b"\n" and load_key(path) == KEY
    assert (path.stat().st_mode & 0o777) == 0o600 and key_file_warning(path) is None
    with pytest.raises(SigningKeyError):
        save_key(path, KEY[:16])
    assert load_key(path) == KEY  # the refused key did not touch the file
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind
    path.chmod(0o644)
    assert "chmod 600" in key_file_warning(path)
    assert key_file_warning(tmp_path / "missing") is None


def test_state_file_next_to_the_key(tmp_path):
    path = state_path(tmp_path / "key")
    assert path == tmp_path / "key.timestamp"
    assert load_state(path) == SigningState()  # missing: empty
    st = SigningState(123, {(0, 255, 190): 7, (1, 1, 1): 9})
    save_state(path, st)
    assert load_state(path) == st and (path.stat().st_mode & 0o777) == 0o600
    path.write_text('{"v": 1, "timestamp": -5}')
    assert load_state(path) == SigningState()  # refused, not trusted


def test_wall_timestamp_is_the_signing_time_of_now():
    before = signing_timestamp(time.time())
    ts = wall_timestamp()
    assert before <= ts <= signing_timestamp(time.time())


def test_the_sitl_vehicle_reads_the_same_key_files(tmp_path):
    """sitl/ reads its key file itself (it imports nothing from flightctl): same forms, same errors."""
    from sitl.mavlink_vehicle import read_key_file

    path = tmp_path / "key"
    save_key(path, KEY)
    assert read_key_file(str(path)) == load_key(path) == KEY
    (tmp_path / "raw").write_bytes(KEY)
    assert read_key_file(str(tmp_path / "raw")) == KEY
    (tmp_path / "zero").write_text("00" * 32)
    with pytest.raises(SigningKeyError, match="zero"):
        read_key_file(str(tmp_path / "zero"))
    with pytest.raises(SigningKeyError, match="cannot read"):
        read_key_file(str(tmp_path / "missing"))
