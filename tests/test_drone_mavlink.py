"""The MAVLink adapter against a stand-in autopilot on 127.0.0.1 (tests/fake_autopilot.py): every
message the adapter sends is decoded by pymavlink on the vehicle's side and checked there."""

from __future__ import annotations

import math
import socket
import time

import pytest

pytest.importorskip("pymavlink")

from fake_autopilot import BRAKE, GUIDED, LAND, PX4_LOITER, PX4_OFFBOARD, FakeAutopilot, free_port  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from depthnet.drone import DroneError, open_drone  # noqa: E402
from depthnet.follow.types import HOLD, VelocityCommand  # noqa: E402

ML = mavutil.mavlink
MODE_CHANGING = (ML.MAV_CMD_COMPONENT_ARM_DISARM, ML.MAV_CMD_DO_SET_MODE, ML.MAV_CMD_NAV_TAKEOFF)


@pytest.fixture
def fake(request):
    kw = getattr(request, "param", {})
    f = FakeAutopilot(**kw)
    yield f
    f.close()


def adapter(fake, **kw):
    # these tests hold one command for seconds; the watchdog that holds a silent ground station's
    # vehicle (command_timeout_s) has a test of its own
    kw.setdefault("command_timeout_s", 30.0)
    lines: list[str] = []
    drone = open_drone(fake.url, log=lines.append, **kw)
    drone.lines = lines
    return drone


def wait_until(pred, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def setpoints(fake, since=0.0):
    return [(t, m) for t, m in fake.messages("SET_POSITION_TARGET_LOCAL_NED") if t >= since]


@pytest.mark.parametrize(
    "fake", [{"armed": True, "mode": GUIDED, "altitude": 1.5, "yaw": 0.3, "transport": "tcp"}], indirect=True
)
def test_streams_clamped_map_setpoints_without_arming(fake):
    drone = adapter(fake, max_speed=0.5, max_yaw_rate=math.radians(45))
    drone.connect(5.0)
    try:
        assert drone.frame == "map"  # connect waits for the odometry a vehicle streams
        assert wait_until(lambda: drone.telemetry().battery is not None)  # SYS_STATUS at 2 Hz
        tel = drone.telemetry()
        assert tel.link_alive and tel.armed and tel.mode == "GUIDED" and tel.battery == 87
        # NED (0, 0, -1.5), yaw 0.3 from North = ENU (0, 0, 1.5), yaw pi/2 - 0.3 from East
        assert tel.pose == pytest.approx((0.0, 0.0, 1.5, math.pi / 2 - 0.3), abs=1e-3)
        start = time.monotonic()
        # 2 m/s East and 2 rad/s CCW: clamped to 0.5 m/s and 45 deg/s
        drone.send(VelocityCommand(2.0, 0.0, 0.0, 2.0, "map"), {"mode": "TRACK"})
        time.sleep(3.0)
        sps = setpoints(fake, start + 0.2)
        last = sps[-1][1]
        assert last.coordinate_frame == ML.MAV_FRAME_LOCAL_NED and last.type_mask == 0x5C7
        assert (last.vx, last.vy) == pytest.approx((0.0, 0.5), abs=0.02)  # East is NED y
        assert math.sqrt(last.vx**2 + last.vy**2 + last.vz**2) <= 0.5 + 1e-6
        assert last.yaw_rate == pytest.approx(-math.radians(45), abs=1e-4)  # CCW = negative NED
        # the vehicle flew East: the adapter reports it as +x in the map frame
        assert drone.telemetry().pose[0] == pytest.approx(0.5 * (time.monotonic() - start), abs=0.35)
        # streaming rate and gaps, measured on the vehicle's side
        times = [t for t, _ in setpoints(fake)]
        gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
        rate = (len(times) - 1) / (times[-1] - times[0])
        assert 17.0 < rate < 22.0 and max(gaps) < 0.2
        stats = drone.stats()
        assert 18.0 < stats["setpoint_rate_hz"] < 21.0 and stats["largest_gap_s"] < 0.2
        assert stats["max_speed_reported_m_s"] == pytest.approx(0.5, abs=0.05)
        # a GCS heartbeat at 1 Hz, the telemetry rates asked for, nothing arming or changing modes
        hbs = [t for t, m in fake.messages("HEARTBEAT") if m.type == ML.MAV_TYPE_GCS]
        span = hbs[-1] - hbs[0]
        assert len(hbs) >= 3 and 0.8 < span / (len(hbs) - 1) < 1.2
        assert fake.rates[ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED] >= 10
        assert fake.rates[ML.MAVLINK_MSG_ID_ATTITUDE] >= 10
        assert not [c for c in fake.commands() if c.command in MODE_CHANGING]
        assert not fake.messages("SET_MODE")
        # nothing at all before the vehicle's first heartbeat
        assert min(t for t, _ in fake.received) >= fake.first_heartbeat_at
    finally:
        drone.close()


@pytest.mark.parametrize("fake", [{"armed": True, "mode": GUIDED, "altitude": 1.5}], indirect=True)
def test_holds_the_link_up_altitude_and_holds_position(fake):
    drone = adapter(fake)
    drone.connect(5.0)
    try:
        assert wait_until(lambda: drone.frame == "map")
        drone.send(VelocityCommand(0.2, 0.0, 0.0, 0.0, "map"))
        time.sleep(0.3)
        fake.pos[2] = -1.2  # a gust pushes it 0.3 m down
        time.sleep(0.5)
        vd = setpoints(fake)[-1][1].vz
        assert vd < -0.1  # climbing back (NED z down) towards the 1.5 m it had at link-up
        assert wait_until(lambda: abs(fake.pos[2] + 1.5) < 0.05, 4.0)
        drone.send(HOLD)
        time.sleep(0.4)
        m = setpoints(fake)[-1][1]
        assert m.coordinate_frame == ML.MAV_FRAME_LOCAL_NED and m.type_mask == 0x9F8
        assert m.z == pytest.approx(-1.5, abs=0.06) and abs(m.vx) + abs(m.vy) == 0.0
    finally:
        drone.close()


@pytest.mark.parametrize("fake", [{"armed": True, "mode": GUIDED, "altitude": 1.5}], indirect=True)
def test_a_ground_station_that_stops_sending_gets_its_vehicle_held(fake):
    """No `send` for command_timeout_s (the station's sender thread stalled or died): the stream
    turns into position holds by itself, counted and logged, and flies again on the next send."""
    drone = adapter(fake, command_timeout_s=0.5)
    drone.connect(5.0)
    try:
        assert wait_until(lambda: drone.frame == "map")
        sent = time.monotonic()
        drone.send(VelocityCommand(0.3, 0.0, 0.0, 0.0, "map"))  # East
        time.sleep(1.5)
        sps = setpoints(fake, sent + 0.1)
        early = [m for t, m in sps if t < sent + 0.4]
        late = [m for t, m in sps if t > sent + 0.7]
        assert early and all(m.type_mask == 0x5C7 and m.vy == pytest.approx(0.3, abs=0.02) for m in early)
        assert len(late) >= 10 and all(m.type_mask == 0x9F8 and m.vx == m.vy == 0.0 for m in late)
        assert late[-1].z == pytest.approx(-1.5, abs=0.06)  # the altitude it flew at
        held = drone.stats()["stale_holds"]
        assert held >= 10 and any("no command for" in line for line in drone.lines)
        again = time.monotonic()
        drone.send(VelocityCommand(0.0, 0.3, 0.0, 0.0, "map"))  # North
        time.sleep(0.3)
        m = setpoints(fake, again + 0.1)[-1][1]
        assert m.type_mask == 0x5C7 and m.vx == pytest.approx(0.3, abs=0.02)
        assert any("commands again" in line for line in drone.lines)
    finally:
        drone.close()


@pytest.mark.parametrize(
    "fake", [{"armed": True, "mode": GUIDED, "odometry": False, "yaw": 1.0}], indirect=True
)
def test_body_frame_without_odometry(fake):
    drone = adapter(fake)
    drone.connect(5.0)
    try:
        time.sleep(0.5)
        assert drone.frame == "body" and drone.telemetry().pose is None
        drone.send(VelocityCommand(0.3, 0.2, 0.1, 0.1, "body"))  # forward, left, up, CCW
        time.sleep(0.3)
        m = setpoints(fake)[-1][1]
        assert m.coordinate_frame == ML.MAV_FRAME_BODY_OFFSET_NED and m.type_mask == 0x5C7
        assert (m.vx, m.vy, m.vz, m.yaw_rate) == pytest.approx((0.3, -0.2, -0.1, -0.1))
        drone.send(VelocityCommand(0.3, 0.0, 0.0, 0.0, "map"))  # no yaw to rotate it by: a hold
        time.sleep(0.3)
        m = setpoints(fake)[-1][1]
        assert (m.vx, m.vy, m.vz) == (0.0, 0.0, 0.0) and drone.stats()["map_without_odometry"] > 0
        # no LOCAL_POSITION_NED arrives: asked for again every 2 s
        time.sleep(1.6)
        asked = [c for c in fake.commands(ML.MAV_CMD_SET_MESSAGE_INTERVAL) if c.param1 == 32]
        assert len(asked) >= 2 and all(c.param2 == 1e5 for c in asked)
    finally:
        drone.close()


@pytest.mark.parametrize("fake", [{"odometry_after_s": 1.0, "arm_refusals": 2}], indirect=True)
def test_ardupilot_takeoff_retries_arming_then_lands_until_disarmed(fake):
    drone = adapter(fake)
    drone.connect(5.0)
    try:
        drone.takeoff(1.2, timeout_s=20.0)
        assert fake.pos[2] == pytest.approx(-1.2, abs=0.15)
        cmds = [c.command for c in fake.commands() if c.command in MODE_CHANGING]
        assert cmds[0] == ML.MAV_CMD_DO_SET_MODE and cmds.count(ML.MAV_CMD_COMPONENT_ARM_DISARM) == 3
        assert cmds[-1] == ML.MAV_CMD_NAV_TAKEOFF
        assert fake.commands(ML.MAV_CMD_DO_SET_MODE)[0].param2 == GUIDED
        assert fake.commands(ML.MAV_CMD_NAV_TAKEOFF)[0].param7 == pytest.approx(1.2)
        assert any("PreArm: Gyros inconsistent" in line for line in drone.lines)
        drone.send(VelocityCommand(0.0, 0.3, 0.0, 0.0, "map"))
        time.sleep(0.5)
        assert setpoints(fake)[-1][1].vx == pytest.approx(0.3, abs=0.02)  # North
        drone.land(timeout_s=10.0)
        assert not fake.armed and fake.commands(ML.MAV_CMD_NAV_LAND)
        landed_at = fake.commands(ML.MAV_CMD_NAV_LAND)[0]
        t_land = next(t for t, m in fake.messages("COMMAND_LONG") if m is landed_at)
        time.sleep(0.3)
        assert not setpoints(fake, t_land + 0.1)  # streaming stopped with the land command
    finally:
        drone.close()


@pytest.mark.parametrize("fake", [{"arm_refusals": -1}], indirect=True)
def test_arming_timeout_names_the_vehicles_reasons(fake):
    drone = adapter(fake)
    drone.connect(5.0)
    try:
        with pytest.raises(DroneError, match="PreArm: Gyros inconsistent") as e:
            drone.takeoff(1.2, timeout_s=4.0)
        assert fake.url in str(e.value)
    finally:
        drone.close()


@pytest.mark.parametrize("fake", [{"autopilot": "px4"}], indirect=True)
def test_px4_takeoff_in_offboard_bounded_then_hover(fake):
    drone = adapter(fake, max_speed=0.5)
    drone.connect(5.0)
    try:
        assert drone.autopilot == "px4"
        drone.takeoff(1.0, timeout_s=15.0)
        assert fake.custom_mode == PX4_OFFBOARD and fake.armed
        climbs = [m.vz for _, m in setpoints(fake) if m.type_mask == 0x5C7]
        assert min(climbs) == pytest.approx(-0.5, abs=0.01)  # climbed at max_speed, no faster
        drone.hover()
        assert fake.custom_mode == PX4_LOITER
        mode = fake.commands(ML.MAV_CMD_DO_SET_MODE)[-1]
        assert (mode.param2, mode.param3) == (4, 3)
    finally:
        drone.close()


@pytest.mark.parametrize("fake", [{"armed": True, "mode": GUIDED, "altitude": 1.0}], indirect=True)
def test_ardupilot_hover_is_brake(fake):
    drone = adapter(fake)
    drone.connect(5.0)
    try:
        drone.hover()
        assert fake.custom_mode == BRAKE
    finally:
        drone.close()


def test_silent_and_unreachable_vehicles_are_reported_with_the_url():
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    url = f"mavlink:tcp:127.0.0.1:{listener.getsockname()[1]}"
    try:
        drone = open_drone(url)
        t = time.monotonic()
        with pytest.raises(DroneError, match="no autopilot HEARTBEAT") as e:
            drone.connect(1.5)
        assert url in str(e.value) and time.monotonic() - t < 3.0
    finally:
        listener.close()
    for url in (
        f"mavlink:tcp:127.0.0.1:{free_port(socket.SOCK_STREAM)}",
        f"mavlink:udpin:127.0.0.1:{free_port()}",
    ):
        t = time.monotonic()
        with pytest.raises(DroneError) as e:
            open_drone(url).connect(2.0)
        assert url in str(e.value) and time.monotonic() - t < 4.0


@pytest.mark.parametrize(
    "url",
    [
        "mavlink:",
        "mavlink:tcp:127.0.0.1",
        "mavlink:tcp:127.0.0.1:99999",
        "mavlink:14550",
        "mavlink:udpin::14550",
    ],
)
def test_malformed_urls_are_clear_errors(url):
    with pytest.raises(ValueError, match="--drone") as e:
        open_drone(url)
    assert repr(url) in str(e.value)


def test_mode_tables():
    from depthnet.drone.mavlink_modes import custom_mode, mode_name, parse_mavlink_url

    assert custom_mode("ardupilot", "GUIDED") == 4 and custom_mode("ardupilot", "BRAKE") == 17
    assert custom_mode("px4", "OFFBOARD") == 6 << 16 and mode_name("px4", PX4_LOITER) == "AUTO.LOITER"
    assert parse_mavlink_url("mavlink:/dev/ttyUSB0,921600") == ("/dev/ttyUSB0", 921600)
    assert parse_mavlink_url("mavlink:udpin:0.0.0.0:14550") == ("udpin:0.0.0.0:14550", 0)


@pytest.mark.parametrize("fake", [{"armed": True, "mode": GUIDED, "altitude": 1.5}], indirect=True)
def test_the_ground_station_holds_then_lands_a_vehicle_that_lost_its_odometry(fake):
    """The ground station's flight (supervisor + this adapter) over the wire: the vehicle's
    odometry stops mid-flight; once the adapter calls it stale (odometry_timeout_s) the setpoints
    are zero velocity, and after link_land_s the vehicle gets MAV_CMD_NAV_LAND."""
    from depthnet.follow.controller import Command
    from depthnet.follow.safety import SafetyConfig
    from depthnet.station.flight import Flight

    flight = Flight(adapter(fake), SafetyConfig(link_land_s=1.5))
    assert flight.connect(5.0) == "map"
    lost_at = None
    try:
        end = time.monotonic() + 12.0
        while time.monotonic() < end and not flight.landed:
            now = time.monotonic()
            cmd = Command(t=now, mode="TRACK", psi_c=math.pi / 2, p_c=(1.0, 0.0))  # 1 m East
            flight.on_frame(cmd, flight.pose(), None, 100.0, 0.0)
            if flight.thread is None:
                flight.start()
                started = now
            if lost_at is None and now - started > 1.0:
                fake.odometry, lost_at = False, now  # LOCAL_POSITION_NED and ATTITUDE stop
            time.sleep(0.1)
        assert flight.landed
        lands = fake.commands(ML.MAV_CMD_NAV_LAND)
        t_land = next(t for t, m in fake.messages("COMMAND_LONG") if m is lands[0])
        stale = lost_at + flight.adapter.odometry_timeout_s
        assert t_land - stale == pytest.approx(1.5, abs=0.4)
        flown = [m for t, m in setpoints(fake, started + 0.3) if t < lost_at]
        assert flown and all(m.type_mask == 0x5C7 and m.vy > 0.1 for m in flown)  # East, NED y
        held = [m for t, m in setpoints(fake, stale + 0.2) if t < t_land]
        assert len(held) >= 15 and all((m.vx, m.vy, m.vz, m.yaw_rate) == (0, 0, 0, 0) for m in held)
        counts = flight.stats()["interventions"]
        assert counts["odometry_lost_hold"] == 1 and counts["odometry_lost_land"] == 1
    finally:
        flight.finish("end")


@pytest.mark.parametrize("fake", [{"armed": True, "mode": GUIDED, "altitude": 1.5}], indirect=True)
def test_a_radio_link_lost_for_longer_than_link_land_s_lands_the_vehicle_when_it_is_back(fake, caplog):
    """The radio link down for 8 s in the map frame (no heartbeat, no odometry): the ground
    station logs the loss, its supervisor holds and then lands; the landing that could not arrive
    goes out again until the vehicle, reachable again, takes it and lands until disarmed."""
    from depthnet.follow.controller import Command
    from depthnet.follow.safety import SafetyConfig
    from depthnet.station.flight import Flight

    flight = Flight(adapter(fake), SafetyConfig(link_land_s=2.0))
    assert flight.connect(5.0) == "map"
    down = up = None
    with caplog.at_level("ERROR", logger="depthnet.station.flight"):
        try:
            end = time.monotonic() + 40.0
            while time.monotonic() < end and not flight.landed:
                now = time.monotonic()
                cmd = Command(t=now, mode="TRACK", psi_c=math.pi / 2, p_c=(1.0, 0.0))
                flight.on_frame(cmd, flight.pose(), None, 100.0, 0.0)
                if flight.thread is None:
                    flight.start()
                    started = now
                if down is None and now - started > 1.0:
                    fake.silent, down = True, now
                if up is None and down is not None and now - down > 8.0:
                    fake.silent, up = False, now
                time.sleep(0.1)
            assert flight.landed and not fake.armed
        finally:
            flight.finish("end")
    # the landing, by MAV_CMD_NAV_LAND or by the LAND mode (its fallback), arrived after the link
    landing = [t for t, m in fake.messages("COMMAND_LONG") if m.command == ML.MAV_CMD_NAV_LAND]
    landing += [t for t, m in fake.messages("SET_MODE") if m.custom_mode == LAND]
    landing += [
        t
        for t, m in fake.messages("COMMAND_LONG")
        if m.command == ML.MAV_CMD_DO_SET_MODE and m.param2 == LAND
    ]
    assert landing and min(landing) >= up and fake.pos[2] == 0.0
    # once the link is back the vehicle gets holds (the sender thread waits in land(): the adapter's
    # watchdog), never the velocity it flew before the loss
    after = [m for _, m in setpoints(fake, up)]
    assert after and all(m.type_mask == 0x9F8 or (m.vx, m.vy, m.vz) == (0, 0, 0) for m in after)
    lines = flight.adapter.lines
    assert any("link lost: no HEARTBEAT" in m for m in lines) and any("link back after" in m for m in lines)
    assert any("mode GUIDED -> LAND" in m for m in lines)
    stats = flight.stats()
    assert stats["adapter"]["link_losses"] == 1 and stats["interventions"]["odometry_lost_land"] == 1
