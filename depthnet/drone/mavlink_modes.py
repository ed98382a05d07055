"""MAVLink constants of the adapter: the connection URL, the autopilots' flight modes, type masks.

Kept apart from `depthnet.drone.mavlink` so that the URL check and the mode tables need no
pymavlink (a malformed ``--drone`` is an error before any import or any work).

Modes. ArduCopter numbers its modes in HEARTBEAT.custom_mode (GUIDED 4, LAND 9, BRAKE 17, ...);
PX4 packs a main mode in bits 16-23 and a sub mode in bits 24-31 (OFFBOARD is main mode 6;
AUTO.LOITER main 4, sub 3). `MAV_CMD_DO_SET_MODE` takes param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
and param2 = the ArduPilot number, or param2 = PX4's main mode and param3 its sub mode.
"""

from __future__ import annotations

import re

#: MAV_AUTOPILOT values of the two autopilots the adapter knows
AUTOPILOT_ARDUPILOT = 3
AUTOPILOT_PX4 = 12

ARDUCOPTER_MODES = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "POSHOLD": 16,
    "BRAKE": 17,
}
#: PX4 mode name -> (main mode, sub mode)
PX4_MODES = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
#: the mode the follow loop flies in, and the one ``--on-exit hover`` switches to
FOLLOW_MODE = {"ardupilot": "GUIDED", "px4": "OFFBOARD"}
HOVER_MODE = {"ardupilot": "BRAKE", "px4": "AUTO.LOITER"}
LAND_MODE = {"ardupilot": "LAND", "px4": "AUTO.LAND"}

# POSITION_TARGET_TYPEMASK bits: a set bit means "ignore this field"
IGNORE_POSITION = 1 | 2 | 4
IGNORE_VELOCITY = 8 | 16 | 32
IGNORE_ACCEL = 64 | 128 | 256
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
#: velocity and yaw rate used (0x5C7)
MASK_VELOCITY_YAW_RATE = IGNORE_POSITION | IGNORE_ACCEL | IGNORE_YAW
#: position and yaw used (0x9F8): holding a pose
MASK_POSITION_YAW = IGNORE_VELOCITY | IGNORE_ACCEL | IGNORE_YAW_RATE


def custom_mode(autopilot: str, name: str) -> int:
    """HEARTBEAT.custom_mode of mode ``name`` on ``autopilot`` ("ardupilot" or "px4")."""
    if autopilot == "ardupilot":
        return ARDUCOPTER_MODES[name]
    main, sub = PX4_MODES[name]
    return (main << 16) | (sub << 24)


def set_mode_params(autopilot: str, name: str) -> tuple[float, float, float]:
    """param1..3 of MAV_CMD_DO_SET_MODE for mode ``name``."""
    if autopilot == "ardupilot":
        return 1.0, float(ARDUCOPTER_MODES[name]), 0.0
    main, sub = PX4_MODES[name]
    return 1.0, float(main), float(sub)


def mode_name(autopilot: str, custom: int) -> str:
    """The name of HEARTBEAT.custom_mode ``custom`` (``"mode N"`` for one not in the tables)."""
    if autopilot == "ardupilot":
        names = {v: k for k, v in ARDUCOPTER_MODES.items()}
        return names.get(int(custom), f"mode {custom}")
    if autopilot == "px4":
        main, sub = (int(custom) >> 16) & 0xFF, (int(custom) >> 24) & 0xFF
        for k, (m, s) in PX4_MODES.items():
            if m == main and (s == sub or m != 4):
                return k
        return f"mode {main}.{sub}"
    return f"mode {custom}"


_NET = re.compile(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin):(?P<host>[^:\s]+):(?P<port>\d+)$")
_SERIAL = re.compile(r"^(?P<dev>(/dev/|COM)[^,\s]+)(,(?P<baud>\d+))?$")


def parse_mavlink_url(url: str) -> tuple[str, int]:
    """``mavlink:CONNECTION`` -> (pymavlink device, baud). CONNECTION is a pymavlink connection
    string: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udp:HOST:PORT``, ``tcp:HOST:PORT``,
    ``tcpin:HOST:PORT``, or a serial port with an optional baud rate (``/dev/ttyACM0``,
    ``/dev/ttyUSB0,57600``, ``COM3,921600``; default 57600). ValueError naming the URL otherwise."""
    form = "mavlink:udpin:0.0.0.0:14550, mavlink:tcp:127.0.0.1:5760 or mavlink:/dev/ttyUSB0,57600"
    if not isinstance(url, str) or not url.lower().startswith("mavlink:"):
        raise ValueError(f"--drone {url!r}: expected {form}")
    conn = url[len("mavlink:") :].strip()
    m = _NET.match(conn)
    if m:
        port = int(m["port"])
        if not 0 < port < 65536:
            raise ValueError(f"--drone {url!r}: port {port} is not in 1..65535")
        return conn, 0
    m = _SERIAL.match(conn)
    if m:
        return m["dev"], int(m["baud"] or 57600)
    raise ValueError(f"--drone {url!r}: {conn!r} is not a MAVLink connection; expected {form}")
