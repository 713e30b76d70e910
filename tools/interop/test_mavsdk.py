"""Interoperability: fly `swarmsign sim` with MAVSDK (PyPI `mavsdk` 4.x, the native binding of
MAVSDK C++), on both flavours, as a MAVSDK user would: discovery, telemetry, health (armable,
local / global / home position), info (AUTOPILOT_VERSION), parameters, arm, takeoff, offboard
started after ONE setpoint, a square, offboard stop, goto, RTL; and a second flight that lands.

Run:  bash tools/setup.sh && cargo build && .venv/bin/python -m pytest tools/interop -q
"""

import asyncio
import math

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from simproc import Sim

ALT_M = 3.0
SQUARE = [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)]
FLAVOURS = {
    # flavour: (autopilot, a float parameter, an int parameter, flight_sw_major)
    "px4": (Autopilot.PX4, "COM_OF_LOSS_T", "COM_OBL_RC_ACT", 1),
    "ardupilot": (Autopilot.ARDUPILOT, "GUID_TIMEOUT", "FENCE_ACTION", 4),
}


async def first(agen, pred=lambda _: True, timeout=5.0, what="condition"):
    """The first item of a MAVSDK subscription that satisfies pred (then unsubscribe)."""
    async def scan():
        async for x in agen:
            if pred(x):
                return x
    try:
        return await asyncio.wait_for(scan(), timeout)
    except asyncio.TimeoutError:
        raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None
    finally:
        await agen.aclose()


class Drone:
    """One MAVSDK instance talking to one sim (a PX4 sim answers only the first UDP peer)."""

    def __init__(self, mav, system):
        self.mav, self.system = mav, system
        self.tel, self.act = TelemetryAsync(system), ActionAsync(system)
        self.info, self.param, self.off = InfoAsync(system), ParamAsync(system), OffboardAsync(system)

    async def ned(self):
        return (await first(self.tel.subscribe_position_velocity_ned(), what="LOCAL_POSITION_NED")).position

    async def mode_is(self, modes, timeout=5.0):
        return await first(self.tel.subscribe_flight_mode(), lambda m: m in modes, timeout, f"mode {modes}")

    async def take_off(self):
        await self.act.set_takeoff_altitude(ALT_M)  # PX4: MIS_TAKEOFF_ALT; ArduPilot: kept in MAVSDK
        await self.act.arm()
        await first(self.tel.subscribe_armed(), bool, 3, "armed")
        await self.act.takeoff()  # ArduPilot: GUIDED, then NAV_TAKEOFF param7 = ALT_M
        await first(self.tel.subscribe_position_velocity_ned(),
                    lambda p: p.position.down_m < -(ALT_M - 0.5), 15, "takeoff height")

    async def wait_landed_disarmed(self, timeout=40.0):
        await first(self.tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, timeout, "landed")
        await first(self.tel.subscribe_armed(), lambda a: not a, 10, "auto-disarm")


async def connect(sim: Sim) -> Drone:
    mav = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mav.add_any_connection(f"udpout://127.0.0.1:{sim.port}")
    system = await mav.first_autopilot(timeout_s=10.0)
    assert system is not None, "no autopilot discovered"
    assert await system.is_connected()
    return Drone(mav, system)


@pytest.fixture(params=sorted(FLAVOURS))
def flavour(request):
    return request.param


@pytest.fixture
def sim(tmp_path, flavour):
    s = Sim(tmp_path, flavour, duration_s=150)
    yield s
    s.stop()


def test_mavsdk_discovers_checks_health_flies_a_square_goes_to_a_point_and_returns(sim, flavour):
    asyncio.run(asyncio.wait_for(_full_session(sim, flavour), 140))


async def _full_session(sim, flavour):
    autopilot, fparam, iparam, major = FLAVOURS[flavour]
    d = await connect(sim)
    try:
        assert await d.system.autopilot_type() == autopilot
        # Health: SYS_STATUS bits, LOCAL_POSITION_NED and HOME_POSITION must all be good.
        assert await first(d.tel.subscribe_health_all_ok(), bool, 10, "health_all_ok")
        health = vars(await first(d.tel.subscribe_health()))
        assert all(health.values()), health
        pos = await first(d.tel.subscribe_position(), what="GLOBAL_POSITION_INT")
        home = await first(d.tel.subscribe_home(), what="HOME_POSITION")
        assert abs(pos.latitude_deg - home.latitude_deg) < 1e-5 and abs(pos.relative_altitude_m) < 0.5
        assert await first(d.tel.subscribe_armed()) is False
        assert await first(d.tel.subscribe_landed_state()) == LandedState.ON_GROUND
        assert (await first(d.tel.subscribe_battery())).remaining_percent > 50
        version = await d.info.get_version()
        assert version.flight_sw_major == major, vars(version)
        # Parameters, float and int (PX4 packs ints bytewise, ArduPilot by C cast).
        f0, i0 = await d.param.get_param_float(fparam), await d.param.get_param_int(iparam)
        await d.param.set_param_float(fparam, f0 + 0.5)
        await d.param.set_param_int(iparam, 2)
        assert await d.param.get_param_float(fparam) == pytest.approx(f0 + 0.5)
        assert await d.param.get_param_int(iparam) == 2
        await d.param.set_param_float(fparam, f0)
        await d.param.set_param_int(iparam, i0)

        ground = await d.ned()
        await d.take_off()
        # Offboard after ONE setpoint (MAVSDK then repeats it at 20 Hz), as PX4 accepts.
        p = await d.ned()
        await d.off.set_position_ned(PositionNedYaw(p.north_m, p.east_m, -ALT_M, 0.0))
        await d.off.start()
        await d.mode_is({FlightMode.OFFBOARD})
        for n, e in SQUARE:
            await d.off.set_position_ned(PositionNedYaw(n, e, -ALT_M, 0.0))
            await first(d.tel.subscribe_position_velocity_ned(),
                        lambda q: math.hypot(q.position.north_m - n, q.position.east_m - e) < 0.3,
                        15, f"corner {n},{e}")
        await d.off.stop()  # PX4: AUTO.LOITER; ArduPilot: BRAKE; MAVSDK reads both as HOLD
        await d.mode_is({FlightMode.HOLD})
        assert not await d.off.is_active()

        # goto_location: COMMAND_INT DO_REPOSITION to a point 3 m north of home, 4 m up.
        target_lat = home.latitude_deg + 3.0 / 111_194.9
        await d.act.set_current_speed(2.0)
        await d.act.goto_location(target_lat, home.longitude_deg, home.absolute_altitude_m + 4.0, 0.0)
        await first(d.tel.subscribe_position_velocity_ned(),
                    lambda q: abs(q.position.north_m - 3.0) < 0.3 and abs(q.position.down_m - (ground.down_m - 4.0)) < 0.3,
                    20, "goto point")

        await d.act.return_to_launch()
        await d.mode_is({FlightMode.RETURN_TO_LAUNCH})
        # The descent stays in RTL, as on both firmwares.
        await first(d.tel.subscribe_landed_state(), lambda s: s == LandedState.LANDING, 30, "landing in RTL")
        assert await first(d.tel.subscribe_flight_mode()) == FlightMode.RETURN_TO_LAUNCH
        await d.wait_landed_disarmed()
    finally:
        d.mav.destroy()


def test_mavsdk_takes_off_and_lands(sim, flavour):
    asyncio.run(asyncio.wait_for(_takeoff_and_land(sim), 90))


async def _takeoff_and_land(sim):
    d = await connect(sim)
    try:
        await first(d.tel.subscribe_health_all_ok(), bool, 10, "health_all_ok")
        await d.take_off()
        await d.act.land()
        await d.mode_is({FlightMode.LAND})
        await d.wait_landed_disarmed()
    finally:
        d.mav.destroy()
