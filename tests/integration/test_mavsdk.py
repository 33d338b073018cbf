"""A stock MAVSDK client flies flightctl over the GCS face like a real vehicle.

MAVSDK-Python is pinned in the ``gcs-test`` extra (``mavsdk==4.1.0``: the native ctypes binding
around libcmavsdk.so, no mavsdk_server / gRPC process). MAVSDK listens (``udpin://``), so flightctl
sends to it with ``--gcs udpout:127.0.0.1:PORT``. MAVSDK's own identity (sysid 245 / compid 190) is
used unchanged: the face answers commands from any ground station.

The script is what a MAVSDK user writes: connect, wait for telemetry, arm, take off, stream offboard
position setpoints, start offboard, fly to a point, stop offboard, land, and see the vehicle disarm.
Vehicle link inproc:// (the linear SITL plant) on the wall clock. Skipped when mavsdk is missing.
"""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
from typing import Any

import pytest
from helpers import wait_until

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python not installed (pip install -e '.[gcs-test]')")
if not mavsdk.__version__.startswith("4."):
    pytest.skip(f"needs the native mavsdk 4.x binding, found {mavsdk.__version__}", allow_module_level=True)

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.info import InfoAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync  # noqa: E402

from flightctl.fly import run_fly  # noqa: E402

TEST_BUDGET_S = 55.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture()
def vehicle():
    """flightctl fly over inproc:// with its GCS face sending to a port MAVSDK will listen on."""
    port = free_port()
    done = threading.Event()
    result: dict[str, Any] = {}

    def fly() -> None:
        try:
            result["doc"] = run_fly("inproc://", None, gcs=f"udpout:127.0.0.1:{port}", install_signals=False,
                                    max_duration=TEST_BUDGET_S, stop=done.is_set)
        except BaseException as exc:  # surfaced by the test
            result["error"] = exc

    th = threading.Thread(target=fly, name="flightctl-fly", daemon=True)
    th.start()
    try:
        yield port, result, done
    finally:
        done.set()
        th.join(timeout=20)
    assert not th.is_alive(), "flightctl fly did not stop"
    assert "error" not in result, result.get("error")


async def first(agen: Any, pred: Any = lambda v: True, timeout: float = 5.0, what: str = "") -> Any:
    """The first value of a MAVSDK subscription that satisfies ``pred`` (closing the subscription)."""

    async def _first() -> Any:
        async for v in agen:
            if pred(v):
                return v
        raise AssertionError(f"subscription {what} ended")

    try:
        return await asyncio.wait_for(_first(), timeout)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None
    finally:
        await agen.aclose()


async def until_accepted(call: Any, timeout: float, what: str) -> Any:
    """``await call()`` again while it raises ``OffboardError``; not accepted within ``timeout`` s ->
    AssertionError naming ``what`` (the async twin of ``helpers.wait_until``: a MAVSDK call is awaited)."""

    async def _retry() -> Any:
        while True:
            try:
                return await call()
            except OffboardError:
                await asyncio.sleep(0.05)  # poll interval

    try:
        return await asyncio.wait_for(_retry(), timeout)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None


async def fly_script(port: int, log: list[str]) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK saw no autopilot heartbeat"
        seen["sysid"] = await system.get_system_id()
        log.append(f"connected to system {seen['sysid']}")
        tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        info, param = InfoAsync(system), ParamAsync(system)
        try:
            # AUTOPILOT_VERSION (REQUEST_MESSAGE 148) and the parameter protocol
            seen["version"] = await asyncio.wait_for(info.get_version(), 5.0)
            seen["fuzzy_gain"] = await asyncio.wait_for(param.get_param_float("FUZZY_GAIN"), 5.0)
            seen["fuzzy_gain_new"] = 0.9 if abs(seen["fuzzy_gain"] - 0.9) > 1e-3 else 0.8
            await asyncio.wait_for(param.set_param_float("FUZZY_GAIN", seen["fuzzy_gain_new"]), 5.0)
            seen["fuzzy_gain_set"] = await asyncio.wait_for(param.get_param_float("FUZZY_GAIN"), 5.0)
            # telemetry
            pos = await first(tel.subscribe_position(), timeout=5.0, what="position")
            seen["position"] = pos
            att = await first(tel.subscribe_attitude_euler(), timeout=5.0, what="attitude_euler")
            seen["attitude"] = att
            pv = await first(tel.subscribe_position_velocity_ned(), timeout=5.0, what="position_velocity_ned")
            seen["pv0"] = pv
            bat = await first(tel.subscribe_battery(), timeout=5.0, what="battery")
            seen["battery"] = bat
            home = await first(tel.subscribe_home(), timeout=5.0, what="home")
            seen["home"] = home
            armed0 = await first(tel.subscribe_armed(), timeout=5.0, what="armed")
            assert armed0 is False
            landed0 = await first(tel.subscribe_landed_state(), lambda s: s != LandedState.UNKNOWN, 5.0,
                                  "landed_state")
            assert landed0 == LandedState.ON_GROUND
            health = await first(tel.subscribe_health(), lambda h: h.is_armable, 5.0, "health.is_armable")
            seen["health"] = health
            log.append("telemetry ok")

            # arm, take off (generic autopilot: MAVSDK sends NAV_TAKEOFF with p7 = its takeoff altitude)
            await action.set_takeoff_altitude(1.0)
            await action.arm()
            await first(tel.subscribe_armed(), lambda a: a, 3.0, "armed = True")
            log.append("armed")
            await action.takeoff()
            await first(tel.subscribe_in_air(), lambda a: a, 5.0, "in_air = True")
            await first(tel.subscribe_position_velocity_ned(), lambda p: -p.position.down_m > 0.85, 10.0,
                        "climb to 1 m")
            log.append("took off")

            # offboard: a setpoint first (MAVSDK streams it at 20 Hz), then start (DO_SET_MODE 6, 0)
            await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -1.0, 0.0))
            await until_accepted(offboard.start, 3.0, "offboard start (denied until our setpoints arrive)")
            mode = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD, 3.0,
                               "flight_mode OFFBOARD")
            seen["offboard_mode"] = mode
            log.append("offboard started")
            await offboard.set_position_ned(PositionNedYaw(1.0, 0.5, -1.2, 0.0))
            target = await first(
                tel.subscribe_position_velocity_ned(),
                lambda p: abs(p.position.north_m - 1.0) < 0.1 and abs(p.position.east_m - 0.5) < 0.1
                and abs(p.position.down_m + 1.2) < 0.1,
                15.0, "reach offboard setpoint (1, 0.5, -1.2) NED",
            )
            seen["target"] = target
            assert await offboard.is_active()
            log.append("offboard setpoint reached")
            await offboard.stop()
            log.append("offboard stopped")

            # land and see it disarm on its own
            await action.land()
            await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 15.0,
                        "landed_state ON_GROUND")
            await first(tel.subscribe_armed(), lambda a: not a, 6.0, "armed = False after landing")
            log.append("landed and disarmed")
        finally:
            for plugin in (param, info, offboard, action, tel):
                plugin.destroy()
    return seen


def test_mavsdk_flies_takeoff_offboard_land(vehicle):
    port, result, done = vehicle
    log: list[str] = []
    t0 = time.monotonic()
    try:
        seen = asyncio.run(asyncio.wait_for(fly_script(port, log), TEST_BUDGET_S - 10.0))
    except BaseException as exc:
        raise AssertionError(f"MAVSDK script failed after {log}: {exc!r}") from exc
    assert time.monotonic() - t0 < TEST_BUDGET_S
    assert seen["sysid"] == 1
    assert (seen["version"].flight_sw_major, seen["version"].flight_sw_minor) == (0, 1)
    assert 0.0 <= seen["fuzzy_gain"] <= 2.0
    assert seen["fuzzy_gain_set"] == pytest.approx(seen["fuzzy_gain_new"])
    # telemetry sanity: home from configs/flight.toml, GLOBAL_POSITION_INT around it, battery reported
    assert seen["home"].latitude_deg == pytest.approx(47.397742, abs=1e-5)
    assert seen["home"].longitude_deg == pytest.approx(8.545594, abs=1e-5)
    assert seen["position"].latitude_deg == pytest.approx(47.397742, abs=1e-4)
    assert seen["position"].relative_altitude_m == pytest.approx(0.0, abs=0.2)
    assert math.isfinite(seen["attitude"].yaw_deg)
    assert seen["battery"].remaining_percent > 0
    assert seen["health"].is_armable
    done.set()
    wait_until(lambda: "doc" in result or "error" in result, 15.0, "flightctl fly to end after the stop")
    doc = result.get("doc")
    assert doc is not None, result.get("error")
    assert doc["final_state"] == "LANDED"
    assert not [f for f in doc["failsafes"] if f.startswith("offboard_loss")], doc["failsafes"]
    assert any(e["kind"] == "param" and e["detail"].startswith("FUZZY_GAIN = ") for e in doc["events"])


# ---- missions: MAVSDK's Mission plugin --------------------------------------------------------------
MISSION_NE = ((0.0, 0.0), (0.8, 0.4), (0.8, 0.4))  # north, east [m]: above home, a waypoint, land there


def _ne_to_latlon(home: Any, north: float, east: float) -> tuple[float, float]:
    r = 6378137.0
    lat = home.latitude_deg + math.degrees(north / r)
    lon = home.longitude_deg + math.degrees(east / (r * math.cos(math.radians(home.latitude_deg))))
    return lat, lon


async def mission_script(port: int, log: list[str]) -> dict[str, Any]:
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan

    seen: dict[str, Any] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK saw no autopilot heartbeat"
        tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        try:
            home = await first(tel.subscribe_home(), timeout=5.0, what="home")
            await first(tel.subscribe_health(), lambda h: h.is_armable, 5.0, "health.is_armable")
            items = []
            for i, (n, e) in enumerate(MISSION_NE):
                lat, lon = _ne_to_latlon(home, n, e)
                items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=1.0,
                                         acceptance_radius_m=0.15, is_fly_through=False,
                                         vehicle_action=MissionItem.VehicleAction.LAND if i == 2 else None))
            seen["uploaded"] = items
            await asyncio.wait_for(mission.upload_mission(MissionPlan(items)), 10.0)
            log.append("uploaded")
            plan = await asyncio.wait_for(mission.download_mission(), 10.0)
            seen["downloaded"] = list(plan.mission_items)
            log.append("downloaded")

            progress: list[tuple[int, int]] = []

            async def watch() -> None:
                async for p in mission.subscribe_mission_progress():
                    progress.append((p.current, p.total))

            watcher = asyncio.ensure_future(watch())
            await action.arm()
            await first(tel.subscribe_armed(), lambda a: a, 3.0, "armed = True")
            await mission.start_mission()
            log.append("mission started")
            await first(tel.subscribe_in_air(), lambda a: a, 8.0, "in_air = True")
            await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 30.0,
                        "landed_state ON_GROUND after the mission")
            pv = await first(tel.subscribe_position_velocity_ned(), timeout=3.0, what="position after landing")
            seen["landed_at"] = (pv.position.north_m, pv.position.east_m)
            await first(tel.subscribe_armed(), lambda a: not a, 6.0, "armed = False after landing")
            seen["finished"] = await mission.is_mission_finished()
            watcher.cancel()
            seen["progress"] = progress
            log.append("landed")
        finally:
            for plugin in (mission, action, tel):
                plugin.destroy()
    return seen


def test_mavsdk_mission_upload_download_fly_and_land_at_the_last_item(vehicle):
    port, result, done = vehicle
    log: list[str] = []
    try:
        seen = asyncio.run(asyncio.wait_for(mission_script(port, log), TEST_BUDGET_S - 10.0))
    except BaseException as exc:
        raise AssertionError(f"MAVSDK mission script failed after {log}: {exc!r}") from exc
    print("progress", seen["progress"], "finished", seen["finished"], "landed at", seen["landed_at"])
    # the download round trip gives back what was uploaded
    assert len(seen["downloaded"]) == len(seen["uploaded"])
    for up, down in zip(seen["uploaded"], seen["downloaded"], strict=True):
        assert down.latitude_deg == pytest.approx(up.latitude_deg, abs=1e-7)
        assert down.longitude_deg == pytest.approx(up.longitude_deg, abs=1e-7)
        assert down.relative_altitude_m == pytest.approx(up.relative_altitude_m, abs=1e-3)
    # progress events up to the last item, and the landing at it
    assert seen["progress"], "no mission progress events"
    assert seen["progress"][-1] == (3, 3) and seen["finished"], seen["progress"]
    assert [c for c, _ in seen["progress"]] == sorted(c for c, _ in seen["progress"])
    n, e = MISSION_NE[-1]
    assert math.hypot(seen["landed_at"][0] - n, seen["landed_at"][1] - e) < 0.25, seen["landed_at"]
    done.set()
    wait_until(lambda: "doc" in result or "error" in result, 15.0, "flightctl fly to end after the stop")
    doc = result.get("doc")
    assert doc is not None and doc["final_state"] == "LANDED"
    assert any(e["kind"] == "mission" and e["detail"] == "item 2 reached" for e in doc["events"])
