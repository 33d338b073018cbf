"""The flight live over the Foxglove WebSocket protocol, read by a client written to the protocol's spec
(the `websockets` package, no foxglove code): the handshake's subprotocol, `serverInfo`, `advertise`,
`subscribe`, and the binary messageData frames (opcode 1, subscription id, log time, JSON payload), during
a real `fly` against the SITL drone over UDP on 127.0.0.1 and during `log serve`."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

from helpers import ardrone_uri, sitl_drone, wait_until  # noqa: E402

from flightctl.fly import run_fly  # noqa: E402
from flightctl.logs.live import LIVE_TOPICS, SUBPROTOCOL, LivePublisher, LiveServer, replay  # noqa: E402
from flightctl.logs.review import read_log  # noqa: E402
from flightctl.logs.schemas import CHANNELS  # noqa: E402
from flightctl.sim import run_sim  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MISSION = """
[mission]
name = "live"
[[leg]]
x = 0.5
y = 0.0
z = 1.0
hold_s = 2.0
"""
OP_MESSAGE_DATA = 0x01


@dataclass
class Frame:
    sub_id: int
    log_time: int
    doc: dict[str, Any]
    raw: bytes


@dataclass
class SpecClient:
    """A Foxglove WebSocket client from the spec: connect, read `serverInfo` and `advertise`, subscribe to
    ``topics`` (subscription ids of our choosing), decode every binary frame. Runs in its own thread."""

    url: str
    topics: tuple[str, ...]
    subprotocols: tuple[str, ...] = (SUBPROTOCOL,)
    junk: bool = False  # send malformed messages after subscribing (the server must shrug them off)
    hang_up_after: int | None = None  # drop the connection (no close frame) after this many frames
    subprotocol: str | None = None
    server_info: dict[str, Any] | None = None
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    subs: dict[int, str] = field(default_factory=dict)
    frames: dict[str, list[Frame]] = field(default_factory=dict)
    error: BaseException | None = None
    closed_by_server: bool = False

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._subscribed = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    def start(self, timeout: float = 10.0) -> SpecClient:
        self._thread.start()
        if not self._subscribed.wait(timeout):
            self.stop()
            raise AssertionError(f"client did not subscribe within {timeout} s: {self.error!r}")
        return self

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        self._thread.join(timeout)
        assert not self._thread.is_alive(), "client thread did not stop"

    async def _main(self) -> None:
        try:
            async with websockets.connect(self.url, subprotocols=list(self.subprotocols), open_timeout=5,
                                          max_size=None) as ws:
                self.subprotocol = ws.subprotocol
                while not set(self.topics) <= set(self.channels):  # serverInfo first, then advertise(s)
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
                    if msg["op"] == "serverInfo":
                        self.server_info = msg
                    elif msg["op"] == "advertise":
                        assert self.server_info is not None, "advertise before serverInfo"
                        self.channels.update({c["topic"]: c for c in msg["channels"]})
                self.subs = {100 + i: t for i, t in enumerate(self.topics)}
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": sid, "channelId": self.channels[t]["id"]} for sid, t in self.subs.items()]}))
                if self.junk:
                    for bad in ("not json", json.dumps({"op": "no-such-op"}), json.dumps({"op": "subscribe"}),
                                json.dumps({"op": "subscribe", "subscriptions": [{"id": 9, "channelId": 99999}]}),
                                json.dumps({"op": "unsubscribe", "subscriptionIds": [12345]}), "{" * 10000):
                        await ws.send(bad)
                    await ws.send(b"\x01\xff\xff\xff\xffjunk")
                    await ws.send(b"\x02")
                self._subscribed.set()
                n = 0
                while not self._stop.is_set():
                    try:
                        data = await asyncio.wait_for(ws.recv(), 0.2)
                    except TimeoutError:
                        continue
                    if isinstance(data, str):
                        continue  # status, advertise of later channels, ...
                    assert data[0] == OP_MESSAGE_DATA, f"unexpected binary opcode {data[0]}"
                    sub_id, log_time = struct.unpack_from("<IQ", data, 1)
                    payload = bytes(data[13:])
                    topic = self.subs[sub_id]
                    self.frames.setdefault(topic, []).append(Frame(sub_id, log_time, json.loads(payload), payload))
                    n += 1
                    if self.hang_up_after is not None and n >= self.hang_up_after:
                        ws.transport.abort()  # a client that vanishes: no close handshake
                        return
        except websockets.exceptions.ConnectionClosedOK:
            self.closed_by_server = True  # the server stopped (end of a replay, end of a flight)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self._subscribed.set()


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SlowClient:
    """Completes the handshake on a raw socket, subscribes to every channel, then never reads."""

    def __init__(self, port: int, channel_ids: list[int]) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.settimeout(5.0)
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head
        sub = json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": c}
                                                               for i, c in enumerate(channel_ids)]}).encode()
        mask = os.urandom(4)
        body = bytes(b ^ mask[i % 4] for i, b in enumerate(sub))
        hdr = bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(sub)) if len(sub) >= 126 else \
            bytes([0x81, 0x80 | len(sub)])
        self.sock.sendall(hdr + mask + body)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture()
def drone():
    with sitl_drone() as srv:
        yield srv



def by_t(docs: list[dict[str, Any]]) -> dict[float, dict[str, Any]]:
    return {d["t"]: d for d in docs}


def test_fly_live_over_the_spec(drone, tmp_path):
    m = tmp_path / "live.toml"
    m.write_text(MISSION)
    pub = LivePublisher("127.0.0.1:0", period_s=0.01)
    client = SpecClient(pub.url, ("/state", "/command")).start()
    try:
        doc = run_fly(ardrone_uri(drone), m, install_signals=False, max_duration=30.0, log=tmp_path / "f.mcap",
                      live=pub)
    finally:
        client.stop()
    assert client.error is None, repr(client.error)
    assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    assert client.subprotocol == SUBPROTOCOL
    assert client.server_info is not None and client.server_info["name"] == "flightctl"
    # the channels and schemas of the log, as JSON Schema
    assert set(client.channels) == set(LIVE_TOPICS)
    for topic, ch in client.channels.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert (ch["schemaName"], json.loads(ch["schema"])) == CHANNELS[topic]
    # only what was subscribed, every frame decoded, log times in order
    assert set(client.frames) == {"/state", "/command"}
    for topic, frames in client.frames.items():
        assert all(f.sub_id == {"/state": 100, "/command": 101}[topic] for f in frames)
        assert [f.log_time for f in frames] == sorted(f.log_time for f in frames)
        assert len(frames) > 500  # ~100 Hz for the whole flight
    states = [f.doc["flight_state"] for f in client.frames["/state"]]
    for s in ("TAKING_OFF", "HOVERING", "MISSION", "LANDING"):
        assert s in states
    # the same JSON as the log, message for message
    log = read_log(tmp_path / "f.mcap")
    for topic in ("/state", "/command"):
        logged = by_t(log.messages[topic])
        live = by_t([f.doc for f in client.frames[topic]])
        assert len(set(live) & set(logged)) >= 0.95 * len(logged)
        assert all(live[t] == logged[t] for t in set(live) & set(logged))
        raw = [f.raw for f in client.frames[topic][:3]]
        assert all(r.startswith(b'{"t":') and b", " not in r for r in raw)  # the log's compact encoding
    health = doc["loop"]["foxglove"]
    assert health["dropped"] == 0 and health["clients"] == 1 and health["published"] > 1000
    assert not [e for e in doc["events"] if e["kind"] == "live_drop"]


def test_clients_that_misbehave_do_not_disturb_the_flight(drone, tmp_path):
    m = tmp_path / "live.toml"
    m.write_text(MISSION)
    pub = LivePublisher("127.0.0.1:0", period_s=0.01)
    slow = SlowClient(pub.port, [ch.id() for ch in pub.server.channels.values()])
    junk = SpecClient(pub.url, ("/state", "/timing"), junk=True).start()
    gone = SpecClient(pub.url, ("/state", "/pose"), hang_up_after=50).start()
    try:
        doc = run_fly(ardrone_uri(drone), m, install_signals=False, max_duration=30.0, live=pub)
    finally:
        junk.stop()
        gone.stop()
        slow.close()
    assert doc["final_state"] == "LANDED" and doc["failsafes"] == []
    states = [e["detail"].split(" (")[0] for e in doc["events"] if e["kind"] == "state"]
    assert states == ["LANDED -> TAKING_OFF", "TAKING_OFF -> HOVERING", "HOVERING -> MISSION",
                      "MISSION -> LANDING", "LANDING -> LANDED"]
    assert doc["link_health"]["malformed"] == 0 and doc["loop"]["send_errors"] == 0
    assert doc["loop"]["foxglove"]["dropped"] == 0
    assert junk.error is None, repr(junk.error)
    # the client that sent junk is still served the whole flight
    states = [f.doc["flight_state"] for f in junk.frames["/state"]]
    assert "MISSION" in states and states[-1] in ("LANDING", "LANDED")
    assert gone.error is None and sum(len(v) for v in gone.frames.values()) == 50
    assert doc["loop"]["foxglove"]["clients"] == 3 and doc["loop"]["foxglove"]["error"] is None


def test_subprotocols_offered():
    """foxglove-sdk serves foxglove.sdk.v1 only: a viewer that asks for both gets it, a viewer that knows
    only foxglove.websocket.v1 (older Lichtblick) is refused in the handshake."""
    server = LiveServer("127.0.0.1:0", {"/state": CHANNELS["/state"]})

    async def connect(protocols: list[str]) -> str | None:
        async with websockets.connect(server.url, subprotocols=protocols, open_timeout=5) as ws:
            info = json.loads(await asyncio.wait_for(ws.recv(), 5))
            assert info["op"] == "serverInfo"
            return ws.subprotocol

    try:
        assert asyncio.run(connect([SUBPROTOCOL])) == SUBPROTOCOL
        assert asyncio.run(connect(["foxglove.websocket.v1", SUBPROTOCOL])) == SUBPROTOCOL
        with pytest.raises(websockets.exceptions.InvalidStatus) as exc:
            asyncio.run(connect(["foxglove.websocket.v1"]))
        assert exc.value.response.status_code == 400
    finally:
        server.close()


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("serve") / "hover.mcap"
    run_sim("hover", duration=3.0, log=path)
    return path


def test_log_serve_replays_the_log(sim_log):
    ready: list[LiveServer] = []
    out: dict[str, Any] = {}
    t = threading.Thread(target=lambda: out.update(replay(sim_log, "127.0.0.1:0", speed=3.0, wait_s=10.0,
                                                           on_ready=ready.append)), daemon=True)
    t.start()
    deadline = time.monotonic() + 10
    while not ready and time.monotonic() < deadline:
        time.sleep(0.01)
    client = SpecClient(ready[0].url, ("/state", "/command")).start()
    t.join(15)
    client.stop()
    assert not t.is_alive() and client.error is None and client.closed_by_server
    log = read_log(sim_log)
    for topic in ("/state", "/command"):
        assert [f.doc for f in client.frames[topic]] == log.messages[topic]
        assert [f.log_time for f in client.frames[topic]] == log.log_time_ns[topic]
    assert json.loads(client.channels["/state"]["schema"]) == CHANNELS["/state"][1]
    # 3 s of log at 3x: about a second of wall time
    assert out["log_duration_s"] == pytest.approx(3.0, abs=0.02)
    assert 0.9 <= out["wall_s"] <= 3.0 and out["clients"] == 1


def test_log_serve_reads_a_log_cut_short(sim_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = sim_log.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # a crash: no summary, no footer, a chunk cut in two
    out = replay(cut, "127.0.0.1:0", speed=100.0, wait_s=0, linger_s=0.0)
    assert 0 < out["messages"] < sum(len(v) for v in read_log(sim_log).messages.values())
    assert "/state" in out["topics"]


def test_log_serve_command_line(sim_log, tmp_path):
    port = free_tcp_port()
    out = tmp_path / "serve.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "flightctl.cli", "log", "serve", str(sim_log), "--foxglove",
                             f"127.0.0.1:{port}", "--speed", "6", "--wait", "15", "--json", str(out)], env=env,
                            stderr=subprocess.PIPE, text=True)
    try:
        client = None
        deadline = time.monotonic() + 15
        while client is None:
            try:
                client = SpecClient(f"ws://127.0.0.1:{port}", ("/command",)).start(timeout=3)
                if client.error is not None:
                    raise OSError(client.error)
            except (AssertionError, OSError):
                client = None
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        rc = proc.wait(15)
        client.stop()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert rc == 0, proc.stderr.read() if proc.stderr else ""
    doc = json.loads(out.read_text())
    assert doc["messages"] > 0 and doc["clients"] == 1
    assert [f.doc for f in client.frames["/command"]] == read_log(sim_log).messages["/command"]


def test_sim_realtime_live_keeps_the_numbers():
    pub = LivePublisher("127.0.0.1:0")
    client = SpecClient(pub.url, ("/state",)).start()
    # the client has sent its subscribe; every frame counts, so wait until the server has taken it in
    wait_until(lambda: pub.server.channels["/state"].has_sinks(), 5.0, "the server to add the client's subscription")
    a = time.monotonic()
    run = run_sim("hover", duration=1.0, live=pub, realtime=True)
    wall = time.monotonic() - a
    client.stop()
    plain = run_sim("hover", duration=1.0)
    assert json.dumps(run.result["metrics"]) == json.dumps(plain.result["metrics"])
    assert 0.95 <= wall <= 3.0  # paced to the wall clock
    got = [round(f.doc["t"], 2) for f in client.frames["/state"]]
    missing = sorted({round(k * 0.01, 2) for k in range(run.loop.stats.steps)} - set(got))
    assert len(client.frames["/state"]) == run.loop.stats.steps, (missing, run.result["loop"].get("foxglove"))
    assert [f.doc["t"] for f in client.frames["/state"]] == plain.trace.t
