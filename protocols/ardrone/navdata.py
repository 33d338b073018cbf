"""AR.Drone navdata codec (drone -> client, UDP port 5554). Sans-IO: bytes in and out.

Packet layout (all little-endian, packed; SDK ``Soft/Common/navdata_common.h``)::

    uint32 header        0x55667788 (node-ar-drone also accepts 0x55667789)
    uint32 ardrone_state DroneState bitfield
    uint32 sequence      incremented for each packet sent, starts at 1
    uint32 vision_flag   bool_t
    option*              uint16 tag; uint16 size (incl. these 4 bytes); uint8 data[size-4]
    checksum option      tag 0xFFFF, size 8, uint32 = sum of all preceding bytes (mod 2**32)

Values stay in the drone's own units here (millidegrees, mm, mm/s, mV): converting to SI is
the driver's job. Every option dataclass documents its units.

Decoding rules (:func:`decode_navdata`), each violation raising :class:`NavdataError` and
nothing else:

* 16 <= length <= :data:`NAVDATA_MAX_SIZE` (4096, the SDK's ``NAVDATA_MAX_SIZE``, which
  pyardrone's ``recvfrom(4096)`` and node's parser also assume);
* header is :data:`NAVDATA_HEADER` or :data:`NAVDATA_HEADER2`;
* every option has ``size >= 4`` and fits in the packet;
* the checksum option, when present, has size 8, matches, and is the last thing in the packet
  (trailing bytes after it would be unverified). A packet without it is accepted unless
  ``require_checksum=True``: a real drone always sends it, so :class:`ClientSession
  <protocols.ardrone.client.ClientSession>` requires it (as node-ar-drone and pyardrone do),
  but hand-made packets in the wild (clj-drone's tests) omit it;
* the options we interpret because a driver needs them, DEMO (tag 0, 148 bytes) and TIME
  (tag 1, 8 bytes), must have exactly their SDK size.

Every other option is decoded only when its size is exactly the SDK 2.0 size (raw_measures,
phys_measures, euler_angles, pwm, watchdog, wifi) and is otherwise kept as :class:`RawOption`,
skipped by its size. Tag 27 in particular is 12 bytes (``zimmu_3000``, SDK 2.0, pyardrone) in
one real capture and 216 bytes (GPS, firmware 2.4.8, node-ar-drone) in the other; we never
interpret it, so both captures decode (and re-encode byte for byte). The emulated drone never
sends it.

Choices where the sources disagree:

* ``NavdataDemo.altitude`` is documented as **mm** (node-ar-drone; client code comparing
  ``altitude > 6000`` for 6 m), not cm (SDK comment, pyardrone, ardrone_autonomy). The bytes
  are the same either way; the unit is the driver's interpretation. Flagged as unresolved in
  ``docs/ardrone-wire.md``.
* ``vbat_flying_percentage`` is **percent** 0-100 (field name, every client, fixture value 50),
  not mV as the SDK comment says.
* State bits 7-9 carry the SDK names (camera / travelling / USB), not the older firmware names
  (fw_file / fw_ver / fw_upd) of the ``ardrone`` packages.
* The wifi option's ``link_quality`` word: the SDK header types it uint32, the SDK's iPhone
  app and node-ar-drone >= 0.3 read it as a float32 ``x`` and report ``1 - x``. We keep the
  raw word and offer both readings (:class:`Wifi`).
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import ClassVar, Final, TypeVar

__all__ = [
    "HEADER_SIZE",
    "HEALTHY_STATE",
    "NAVDATA_HEADER",
    "NAVDATA_HEADER2",
    "NAVDATA_MAX_SIZE",
    "CtrlState",
    "DroneState",
    "EulerAngles",
    "FlyingState",
    "HoveringState",
    "LandingState",
    "Navdata",
    "NavdataDemo",
    "NavdataError",
    "NavdataOption",
    "OptionTag",
    "PhysMeasures",
    "Pwm",
    "RawMeasures",
    "RawOption",
    "TakeoffState",
    "Time",
    "Watchdog",
    "Wifi",
    "ctrl_state",
    "decode_navdata",
    "encode_navdata",
    "navdata_checksum",
    "split_ctrl_state",
]

NAVDATA_HEADER: Final[int] = 0x55667788
"""Magic at offset 0 (bytes ``88 77 66 55``), SDK ``NAVDATA_HEADER``."""
NAVDATA_HEADER2: Final[int] = 0x55667789
"""Alternative magic accepted by node-ar-drone's parser; we accept it too."""
NAVDATA_MAX_SIZE: Final[int] = 4096
"""Largest navdata packet, bytes (SDK ``NAVDATA_MAX_SIZE``)."""
HEADER_SIZE: Final[int] = 16
"""Bytes before the first option."""
CHECKSUM_SIZE: Final[int] = 8
"""Size of the checksum option, bytes."""

_HEADER = struct.Struct("<IIII")
_OPT = struct.Struct("<HH")
_U32 = struct.Struct("<I")
_U32_MOD: Final[int] = 1 << 32


class NavdataError(ValueError):
    """The bytes are not a valid navdata packet. The only exception :func:`decode_navdata` raises
    on bad input."""


class DroneState(enum.IntFlag):
    """``ardrone_state``, the 32-bit state word (SDK ``config.h`` ``ARDRONE_*_MASK``).

    Each member is 1 when the condition holds.
    """

    FLY = 1 << 0
    """Flying (0 = landed)."""
    VIDEO = 1 << 1
    """Video enabled."""
    VISION = 1 << 2
    """Vision enabled."""
    CONTROL = 1 << 3
    """Angular-speed control (0 = Euler-angle control)."""
    ALTITUDE = 1 << 4
    """Altitude control active."""
    USER_FEEDBACK_START = 1 << 5
    """Start button state."""
    COMMAND = 1 << 6
    """Control command ACK: a CONFIG was processed; cleared by ``AT*CTRL=..,5,0``."""
    CAMERA = 1 << 7
    """Camera ready."""
    TRAVELLING = 1 << 8
    """Travelling enabled."""
    USB = 1 << 9
    """USB key ready."""
    NAVDATA_DEMO = 1 << 10
    """Only demo navdata is sent (0 = all navdata)."""
    NAVDATA_BOOTSTRAP = 1 << 11
    """Bootstrap: no navdata options sent."""
    MOTORS = 1 << 12
    """Motors problem."""
    COM_LOST = 1 << 13
    """Communication lost."""
    SOFTWARE_FAULT = 1 << 14
    """Software fault detected: land as soon as possible."""
    VBAT_LOW = 1 << 15
    """Battery too low."""
    USER_EL = 1 << 16
    """User emergency landing on."""
    TIMER_ELAPSED = 1 << 17
    """Timer elapsed."""
    MAGNETO_NEEDS_CALIB = 1 << 18
    """Magnetometer needs calibration."""
    ANGLES_OUT_OF_RANGE = 1 << 19
    """Angles out of range."""
    WIND = 1 << 20
    """Too much wind."""
    ULTRASOUND = 1 << 21
    """Ultrasonic sensor deaf."""
    CUTOUT = 1 << 22
    """Cutout system detected."""
    PIC_VERSION = 1 << 23
    """PIC version number OK."""
    ATCODEC_THREAD_ON = 1 << 24
    """ATCodec thread running."""
    NAVDATA_THREAD_ON = 1 << 25
    """Navdata thread running."""
    VIDEO_THREAD_ON = 1 << 26
    """Video thread running."""
    ACQ_THREAD_ON = 1 << 27
    """Acquisition thread running."""
    CTRL_WATCHDOG = 1 << 28
    """Control loop delayed (> 5 ms)."""
    ADC_WATCHDOG = 1 << 29
    """uart2 delay (> 5 ms)."""
    COM_WATCHDOG = 1 << 30
    """Communication watchdog tripped (no AT traffic for > 50 ms; reset by AT*COMWDG)."""
    EMERGENCY = 1 << 31
    """Emergency (motors cut)."""


HEALTHY_STATE: Final[DroneState] = (
    DroneState.CAMERA
    | DroneState.PIC_VERSION
    | DroneState.ATCODEC_THREAD_ON
    | DroneState.NAVDATA_THREAD_ON
    | DroneState.VIDEO_THREAD_ON
    | DroneState.ACQ_THREAD_ON
)
"""Bits a healthy, idle AR.Drone 2 shows (camera, PIC OK, the four threads), as in the captures."""


class OptionTag(enum.IntEnum):
    """Navdata option tags (SDK ``navdata_keys.h``)."""

    DEMO = 0
    TIME = 1
    RAW_MEASURES = 2
    PHYS_MEASURES = 3
    GYROS_OFFSETS = 4
    EULER_ANGLES = 5
    REFERENCES = 6
    TRIMS = 7
    RC_REFERENCES = 8
    PWM = 9
    ALTITUDE = 10
    VISION_RAW = 11
    VISION_OF = 12
    VISION = 13
    VISION_PERF = 14
    TRACKERS_SEND = 15
    VISION_DETECT = 16
    WATCHDOG = 17
    ADC_DATA_FRAME = 18
    VIDEO_STREAM = 19
    GAMES = 20
    PRESSURE_RAW = 21
    MAGNETO = 22
    WIND_SPEED = 23
    KALMAN_PRESSURE = 24
    HDVIDEO_STREAM = 25
    WIFI = 26
    ZIMMU_3000_OR_GPS = 27
    """12-byte zimmu_3000 (SDK 2.0) or 216-byte GPS (firmware 2.4.8): never interpreted."""
    CHECKSUM = 0xFFFF


class CtrlState(enum.IntEnum):
    """Major control state, the high 16 bits of ``NavdataDemo.ctrl_state`` (``CTRL_STATES``)."""

    DEFAULT = 0
    INIT = 1
    LANDED = 2
    FLYING = 3
    HOVERING = 4
    TEST = 5
    TRANS_TAKEOFF = 6
    TRANS_GOTOFIX = 7
    TRANS_LANDING = 8
    TRANS_LOOPING = 9


class FlyingState(enum.IntEnum):
    """Minor states under :attr:`CtrlState.FLYING`."""

    OK = 0
    LOST_ALT = 1
    LOST_ALT_GO_DOWN = 2
    ALT_OUT_ZONE = 3
    COMBINED_YAW = 4
    BRAKE = 5
    NO_VISION = 6


class HoveringState(enum.IntEnum):
    """Minor states under :attr:`CtrlState.HOVERING`."""

    OK = 0
    YAW = 1
    YAW_LOST_ALT = 2
    YAW_LOST_ALT_GO_DOWN = 3
    ALT_OUT_ZONE = 4
    YAW_ALT_OUT_ZONE = 5
    LOST_ALT = 6
    LOST_ALT_GO_DOWN = 7
    LOST_COM = 8
    LOST_COM_LOST_ALT = 9
    LOST_COM_LOST_ALT_TOO_LONG = 10
    LOST_COM_ALT_OK = 11
    MAGNETO_CALIB = 12
    DEMO = 13


class TakeoffState(enum.IntEnum):
    """Minor states under :attr:`CtrlState.TRANS_TAKEOFF`."""

    GROUND = 0
    AUTO = 1


class LandingState(enum.IntEnum):
    """Minor states under :attr:`CtrlState.TRANS_LANDING`."""

    CLOSED_LOOP = 0
    OPEN_LOOP = 1
    OPEN_LOOP_FAST = 2


def ctrl_state(major: int, minor: int = 0) -> int:
    """Pack a ``ctrl_state`` word: ``major << 16 | minor`` (each 0..65535)."""
    if not (0 <= major <= 0xFFFF and 0 <= minor <= 0xFFFF):
        raise ValueError("major and minor control states are 16-bit")
    return (int(major) << 16) | int(minor)


def split_ctrl_state(value: int) -> tuple[int, int]:
    """Split a ``ctrl_state`` word into ``(major, minor)``, major as a CtrlState if known."""
    major, minor = (value >> 16) & 0xFFFF, value & 0xFFFF
    try:
        return CtrlState(major), minor
    except ValueError:
        return major, minor


# --------------------------------------------------------------------------------------------
# Field validation helpers (construction is validated; decoding always yields valid values)

_INT_RANGES: Final[dict[str, tuple[int, int]]] = {
    "B": (0, 0xFF),
    "H": (0, 0xFFFF),
    "h": (-0x8000, 0x7FFF),
    "I": (0, 0xFFFFFFFF),
    "i": (-0x80000000, 0x7FFFFFFF),
}


def _f32(name: str, x: float) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise TypeError(f"{name} must be a float, got {type(x).__name__}")
    try:
        return float(struct.unpack("<f", struct.pack("<f", x))[0])
    except OverflowError as exc:
        raise ValueError(f"{name}={x!r} is not representable as float32") from exc


def _int(name: str, v: int, code: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"{name} must be an int, got {type(v).__name__}")
    lo, hi = _INT_RANGES[code]
    if not lo <= v <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {v}")
    return int(v)


def _normalise(obj: object, spec: Iterable[tuple[str, str, int]]) -> None:
    """Validate and normalise the fields of a frozen dataclass per ``(name, code, count)``.

    ``code`` is a struct code; ``f`` fields are rounded to float32. count > 1 means a tuple.
    """
    for name, code, count in spec:
        v = getattr(obj, name)
        if count == 1:
            nv: object = _f32(name, v) if code == "f" else _int(name, v, code)
        else:
            items = tuple(v)
            if len(items) != count:
                raise ValueError(f"{name} must have {count} elements, got {len(items)}")
            nv = tuple(_f32(name, x) if code == "f" else _int(name, x, code) for x in items)
        object.__setattr__(obj, name, nv)


def _fmt(spec: Iterable[tuple[str, str, int]]) -> struct.Struct:
    return struct.Struct("<" + "".join(f"{n}{c}" if n > 1 else c for _, c, n in spec))


def _flatten(obj: object, spec: Iterable[tuple[str, str, int]]) -> list[object]:
    out: list[object] = []
    for name, _code, count in spec:
        v = getattr(obj, name)
        if count == 1:
            out.append(v)
        else:
            out.extend(v)
    return out


def _group(values: tuple[object, ...], spec: Iterable[tuple[str, str, int]]) -> dict[str, object]:
    out: dict[str, object] = {}
    i = 0
    for name, _code, count in spec:
        if count == 1:
            out[name] = values[i]
        else:
            out[name] = tuple(values[i : i + count])
        i += count
    return out


# --------------------------------------------------------------------------------------------
# Options


_O = TypeVar("_O", bound="NavdataOption")


@dataclass(frozen=True, slots=True)
class NavdataOption:
    """Base of every option block. Subclasses know their ``tag`` and payload layout."""

    TAG: ClassVar[int] = -1
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = ()
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<")

    def __post_init__(self) -> None:
        _normalise(self, self.SPEC)

    @property
    def tag(self) -> int:
        """The option tag (uint16)."""
        return self.TAG

    @classmethod
    def size(cls) -> int:
        """The SDK 2.0 size of this option in bytes, including the 4-byte tag/size header."""
        return cls.FORMAT.size + 4

    def payload(self) -> bytes:
        """The option's data bytes, without the tag/size header."""
        return self.FORMAT.pack(*_flatten(self, self.SPEC))

    def encode(self) -> bytes:
        """The whole option block: tag, size, payload."""
        data = self.payload()
        return _OPT.pack(self.tag, len(data) + 4) + data

    @classmethod
    def from_payload(cls: type[_O], data: bytes) -> _O:
        """Decode a payload of exactly ``size() - 4`` bytes (``struct.error`` otherwise)."""
        return cls(**_group(cls.FORMAT.unpack(data), cls.SPEC))


_ZERO9: Final[tuple[float, ...]] = (0.0,) * 9
_ZERO3: Final[tuple[float, ...]] = (0.0,) * 3

_DEMO_SPEC: Final = (
    ("ctrl_state", "I", 1),
    ("battery_percent", "I", 1),
    ("theta", "f", 1),
    ("phi", "f", 1),
    ("psi", "f", 1),
    ("altitude", "i", 1),
    ("vx", "f", 1),
    ("vy", "f", 1),
    ("vz", "f", 1),
    ("num_frames", "I", 1),
    ("detection_camera_rot", "f", 9),
    ("detection_camera_trans", "f", 3),
    ("detection_tag_index", "I", 1),
    ("detection_camera_type", "I", 1),
    ("drone_camera_rot", "f", 9),
    ("drone_camera_trans", "f", 3),
)


@dataclass(frozen=True, slots=True)
class NavdataDemo(NavdataOption):
    """NAVDATA_DEMO, tag 0, 148 bytes (SDK ``navdata_demo_t``).

    Attributes
    ----------
    ctrl_state:
        uint32, major control state in the high 16 bits (:class:`CtrlState`), minor in the
        low 16 (:class:`FlyingState`, :class:`HoveringState`...). See :func:`ctrl_state`.
    battery_percent:
        uint32 ``vbat_flying_percentage``, battery charge in percent (0-100).
    theta, phi, psi:
        float32 pitch, roll and yaw in **millidegrees** (psi within +-180000).
    altitude:
        int32 altitude in **mm** (see the module docstring for the cm/mm disagreement).
        Two Python clients read it unsigned: an emulator should not send negative values.
    vx, vy, vz:
        float32 estimated velocity in **mm/s**, body frame.
    num_frames:
        uint32 streamed frame index (unused).
    detection_camera_rot, detection_camera_trans, detection_tag_index, detection_camera_type,
    drone_camera_rot, drone_camera_trans:
        Deprecated vision fields (3x3 matrices as 9 row-major floats, 3-vectors), kept so that a
        packet re-encodes byte for byte.
    """

    ctrl_state: int = 0
    battery_percent: int = 0
    theta: float = 0.0
    phi: float = 0.0
    psi: float = 0.0
    altitude: int = 0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    num_frames: int = 0
    detection_camera_rot: tuple[float, ...] = _ZERO9
    detection_camera_trans: tuple[float, ...] = _ZERO3
    detection_tag_index: int = 0
    detection_camera_type: int = 0
    drone_camera_rot: tuple[float, ...] = _ZERO9
    drone_camera_trans: tuple[float, ...] = _ZERO3

    TAG: ClassVar[int] = OptionTag.DEMO
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = _DEMO_SPEC
    FORMAT: ClassVar[struct.Struct] = _fmt(_DEMO_SPEC)

    @property
    def major(self) -> int:
        """Major control state (a :class:`CtrlState` when known)."""
        return split_ctrl_state(self.ctrl_state)[0]

    @property
    def minor(self) -> int:
        """Minor control state (meaning depends on :attr:`major`)."""
        return self.ctrl_state & 0xFFFF


@dataclass(frozen=True, slots=True)
class Time(NavdataOption):
    """TIME, tag 1, 8 bytes: drone uptime.

    ``raw`` is the uint32 word: upper 11 bits seconds, lower 21 bits microseconds.
    """

    raw: int = 0

    TAG: ClassVar[int] = OptionTag.TIME
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = (("raw", "I", 1),)
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<I")

    @classmethod
    def from_us(cls, t_us: int) -> Time:
        """Build from a time in microseconds (seconds wrap modulo 2048)."""
        s, us = divmod(int(t_us), 1_000_000)
        return cls(((s % 2048) << 21) | us)

    @property
    def seconds(self) -> int:
        """Whole seconds (11 bits)."""
        return self.raw >> 21

    @property
    def microseconds(self) -> int:
        """Microseconds within the second (21 bits)."""
        return self.raw & 0x1FFFFF

    @property
    def total_us(self) -> int:
        """The time in microseconds."""
        return self.seconds * 1_000_000 + self.microseconds


_RAW_SPEC: Final = (
    ("raw_accs", "H", 3),
    ("raw_gyros", "h", 3),
    ("raw_gyros_110", "h", 2),
    ("vbat_raw", "I", 1),
    ("us_debut_echo", "H", 1),
    ("us_fin_echo", "H", 1),
    ("us_association_echo", "H", 1),
    ("us_distance_echo", "H", 1),
    ("us_courbe_temps", "H", 1),
    ("us_courbe_valeur", "H", 1),
    ("us_courbe_ref", "H", 1),
    ("flag_echo_ini", "H", 1),
    ("nb_echo", "H", 1),
    ("sum_echo", "I", 1),
    ("alt_temp_raw", "i", 1),
    ("gradient", "h", 1),
)


@dataclass(frozen=True, slots=True)
class RawMeasures(NavdataOption):
    """RAW_MEASURES, tag 2, 52 bytes (SDK 2.0; AR.Drone 1 firmware sent 40, kept raw then).

    ``raw_accs`` (3 x uint16, ADC counts), ``raw_gyros`` (3 x int16), ``raw_gyros_110``
    (2 x int16), ``vbat_raw`` (uint32, battery voltage in **mV**), ultrasound echo fields
    (uint16), ``sum_echo`` (uint32), ``alt_temp_raw`` (int32, **mm**), ``gradient`` (int16).
    """

    raw_accs: tuple[int, ...] = (0, 0, 0)
    raw_gyros: tuple[int, ...] = (0, 0, 0)
    raw_gyros_110: tuple[int, ...] = (0, 0)
    vbat_raw: int = 0
    us_debut_echo: int = 0
    us_fin_echo: int = 0
    us_association_echo: int = 0
    us_distance_echo: int = 0
    us_courbe_temps: int = 0
    us_courbe_valeur: int = 0
    us_courbe_ref: int = 0
    flag_echo_ini: int = 0
    nb_echo: int = 0
    sum_echo: int = 0
    alt_temp_raw: int = 0
    gradient: int = 0

    TAG: ClassVar[int] = OptionTag.RAW_MEASURES
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = _RAW_SPEC
    FORMAT: ClassVar[struct.Struct] = _fmt(_RAW_SPEC)


_PHYS_SPEC: Final = (
    ("accs_temp", "f", 1),
    ("gyro_temp", "H", 1),
    ("phys_accs", "f", 3),
    ("phys_gyros", "f", 3),
    ("alim3v3", "I", 1),
    ("vref_epson", "I", 1),
    ("vref_idg", "I", 1),
)


@dataclass(frozen=True, slots=True)
class PhysMeasures(NavdataOption):
    """PHYS_MEASURES, tag 3, 46 bytes.

    ``accs_temp`` (float32, accelerometer temperature), ``gyro_temp`` (uint16),
    ``phys_accs`` (3 x float32, **milli-g**), ``phys_gyros`` (3 x float32, **deg/s**),
    ``alim3v3``, ``vref_epson``, ``vref_idg`` (uint32 ADC readings).
    """

    accs_temp: float = 0.0
    gyro_temp: int = 0
    phys_accs: tuple[float, ...] = _ZERO3
    phys_gyros: tuple[float, ...] = _ZERO3
    alim3v3: int = 0
    vref_epson: int = 0
    vref_idg: int = 0

    TAG: ClassVar[int] = OptionTag.PHYS_MEASURES
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = _PHYS_SPEC
    FORMAT: ClassVar[struct.Struct] = _fmt(_PHYS_SPEC)


@dataclass(frozen=True, slots=True)
class EulerAngles(NavdataOption):
    """EULER_ANGLES, tag 5, 12 bytes: accelerometer-derived ``theta_a``, ``phi_a`` (float32,
    **millidegrees**)."""

    theta_a: float = 0.0
    phi_a: float = 0.0

    TAG: ClassVar[int] = OptionTag.EULER_ANGLES
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = (("theta_a", "f", 1), ("phi_a", "f", 1))
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<ff")


_PWM_SPEC: Final = (
    ("motor", "B", 4),
    ("sat_motor", "B", 4),
    ("gaz_feed_forward", "f", 1),
    ("gaz_altitude", "f", 1),
    ("altitude_integral", "f", 1),
    ("vz_ref", "f", 1),
    ("u_pitch", "i", 1),
    ("u_roll", "i", 1),
    ("u_yaw", "i", 1),
    ("yaw_u_i", "f", 1),
    ("u_pitch_planif", "i", 1),
    ("u_roll_planif", "i", 1),
    ("u_yaw_planif", "i", 1),
    ("u_gaz_planif", "f", 1),
    ("current_motor", "H", 4),
    ("altitude_prop", "f", 1),
    ("altitude_der", "f", 1),
)


@dataclass(frozen=True, slots=True)
class Pwm(NavdataOption):
    """PWM, tag 9, 76 bytes: motor commands (``motor``, ``sat_motor``: 4 x uint8 PWM duty,
    0-255), controller internals (float32 / int32), ``current_motor`` (4 x uint16, ADC counts).
    """

    motor: tuple[int, ...] = (0, 0, 0, 0)
    sat_motor: tuple[int, ...] = (0, 0, 0, 0)
    gaz_feed_forward: float = 0.0
    gaz_altitude: float = 0.0
    altitude_integral: float = 0.0
    vz_ref: float = 0.0
    u_pitch: int = 0
    u_roll: int = 0
    u_yaw: int = 0
    yaw_u_i: float = 0.0
    u_pitch_planif: int = 0
    u_roll_planif: int = 0
    u_yaw_planif: int = 0
    u_gaz_planif: float = 0.0
    current_motor: tuple[int, ...] = (0, 0, 0, 0)
    altitude_prop: float = 0.0
    altitude_der: float = 0.0

    TAG: ClassVar[int] = OptionTag.PWM
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = _PWM_SPEC
    FORMAT: ClassVar[struct.Struct] = _fmt(_PWM_SPEC)


@dataclass(frozen=True, slots=True)
class Watchdog(NavdataOption):
    """WATCHDOG, tag 17, 8 bytes: ``watchdog`` (uint32 counter)."""

    watchdog: int = 0

    TAG: ClassVar[int] = OptionTag.WATCHDOG
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = (("watchdog", "I", 1),)
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<I")


@dataclass(frozen=True, slots=True)
class Wifi(NavdataOption):
    """WIFI, tag 26, 8 bytes: the ``link_quality`` word, kept raw (uint32).

    The SDK header types it uint32; the SDK's iPhone app (and node-ar-drone) read it as a
    float32 ``x`` and show ``1 - x``: see :attr:`link_quality`.
    """

    raw: int = 0

    TAG: ClassVar[int] = OptionTag.WIFI
    SPEC: ClassVar[tuple[tuple[str, str, int], ...]] = (("raw", "I", 1),)
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<I")

    @property
    def link_quality(self) -> float:
        """``1 - float32(raw)``, the iPhone-app reading (1.0 = perfect); NaN-safe."""
        x = float(struct.unpack("<f", struct.pack("<I", self.raw))[0])
        return 1.0 - x if math.isfinite(x) else math.nan


@dataclass(frozen=True, slots=True)
class RawOption(NavdataOption):
    """An option we do not interpret (or whose size differs from the SDK 2.0 layout).

    ``option_tag`` is the uint16 tag, ``data`` the payload without the 4-byte header.
    """

    option_tag: int = 0
    data: bytes = b""

    def __post_init__(self) -> None:
        _int("option_tag", self.option_tag, "H")
        if self.option_tag == OptionTag.CHECKSUM:
            raise ValueError("the checksum option is computed, not carried as RawOption")
        object.__setattr__(self, "data", bytes(self.data))
        if len(self.data) > 0xFFFF - 4:
            raise ValueError("option payload too long for a uint16 size")

    @property
    def tag(self) -> int:
        return self.option_tag

    def payload(self) -> bytes:
        return self.data


_TYPED: Final[dict[int, type[NavdataOption]]] = {
    cls.TAG: cls
    for cls in (NavdataDemo, Time, RawMeasures, PhysMeasures, EulerAngles, Pwm, Watchdog, Wifi)
}
_STRICT_TAGS: Final[frozenset[int]] = frozenset({OptionTag.DEMO, OptionTag.TIME})


# --------------------------------------------------------------------------------------------
# Packet


@dataclass(frozen=True, slots=True)
class Navdata:
    """One decoded navdata packet.

    Attributes
    ----------
    state:
        The ``ardrone_state`` word as :class:`DroneState`.
    sequence:
        uint32 packet sequence number (starts at 1, increases per packet).
    vision_flag:
        uint32 ``vision_defined`` (a ``bool_t``).
    options:
        The option blocks in packet order, checksum excluded.
    checksum:
        The checksum value carried by the packet (verified), or None if it had none.
    header:
        The magic, :data:`NAVDATA_HEADER` or :data:`NAVDATA_HEADER2`.
    """

    state: DroneState
    sequence: int
    vision_flag: int = 0
    options: tuple[NavdataOption, ...] = ()
    checksum: int | None = None
    header: int = NAVDATA_HEADER
    _by_tag: dict[int, NavdataOption] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "state", DroneState(self.state))
        object.__setattr__(self, "options", tuple(self.options))
        by_tag: dict[int, NavdataOption] = {}
        for opt in self.options:
            by_tag.setdefault(opt.tag, opt)
        object.__setattr__(self, "_by_tag", by_tag)

    def option(self, cls: type[_O]) -> _O | None:
        """The first option of type ``cls`` in the packet, or None."""
        opt = self._by_tag.get(cls.TAG)
        return opt if isinstance(opt, cls) else None

    def raw_option(self, tag: int) -> NavdataOption | None:
        """The first option with this tag, whatever its type, or None."""
        return self._by_tag.get(tag)

    @property
    def demo(self) -> NavdataDemo | None:
        """The NAVDATA_DEMO option, if present."""
        return self.option(NavdataDemo)

    @property
    def time(self) -> Time | None:
        """The TIME option, if present."""
        return self.option(Time)

    @property
    def bootstrap(self) -> bool:
        """True if the drone is in bootstrap mode (state bit 11)."""
        return DroneState.NAVDATA_BOOTSTRAP in self.state

    def encode(self, *, checksum: bool = True) -> bytes:
        """Re-encode this packet (the checksum is recomputed, not copied)."""
        return encode_navdata(
            self.state,
            self.sequence,
            self.options,
            vision_flag=self.vision_flag,
            header=self.header,
            checksum=checksum,
        )


def navdata_checksum(data: bytes | bytearray | memoryview) -> int:
    """The navdata checksum of ``data``: the sum of its bytes modulo 2**32."""
    return sum(bytes(data)) % _U32_MOD


def decode_navdata(data: bytes, *, require_checksum: bool = False) -> Navdata:
    """Decode one navdata UDP payload. Raises :class:`NavdataError` for anything invalid.

    See the module docstring for the exact rules. ``require_checksum`` rejects packets that
    carry no checksum option.
    """
    buf = bytes(data)
    n = len(buf)
    if n < HEADER_SIZE:
        raise NavdataError(f"truncated: {n} bytes, a header needs {HEADER_SIZE}")
    if n > NAVDATA_MAX_SIZE:
        raise NavdataError(f"oversized: {n} bytes > {NAVDATA_MAX_SIZE}")
    header, state, sequence, vision = _HEADER.unpack_from(buf, 0)
    if header not in (NAVDATA_HEADER, NAVDATA_HEADER2):
        raise NavdataError(f"bad header magic 0x{header:08x}")
    options: list[NavdataOption] = []
    checksum: int | None = None
    off = HEADER_SIZE
    while off < n:
        if n - off < _OPT.size:
            raise NavdataError(f"truncated option header at offset {off}")
        tag, size = _OPT.unpack_from(buf, off)
        if size < _OPT.size:
            raise NavdataError(f"option tag {tag} at offset {off}: bad size {size} (< 4)")
        if off + size > n:
            raise NavdataError(
                f"option tag {tag} at offset {off}: size {size} extends beyond the packet "
                f"({n} bytes)"
            )
        payload = buf[off + 4 : off + size]
        if tag == OptionTag.CHECKSUM:
            if size != CHECKSUM_SIZE:
                raise NavdataError(f"checksum option of size {size}, expected {CHECKSUM_SIZE}")
            (checksum,) = _U32.unpack(payload)
            expected = navdata_checksum(buf[:off])
            if checksum != expected:
                raise NavdataError(f"bad checksum {checksum}, computed {expected}")
            if off + size != n:
                raise NavdataError(f"{n - off - size} bytes after the checksum option")
            break
        cls = _TYPED.get(tag)
        if cls is not None and size == cls.size():
            try:
                options.append(cls.from_payload(payload))
            except (struct.error, ValueError, TypeError) as exc:  # defensive: cannot happen
                raise NavdataError(f"option tag {tag}: {exc}") from None
        elif tag in _STRICT_TAGS:
            expected_size = _TYPED[tag].size()
            raise NavdataError(f"option tag {tag}: bad size {size}, expected {expected_size}")
        else:
            options.append(RawOption(tag, payload))
        off += size
    if checksum is None and require_checksum:
        raise NavdataError("no checksum option")
    return Navdata(DroneState(state), sequence, vision, tuple(options), checksum, header)


def encode_navdata(
    state: DroneState | int,
    sequence: int,
    options: Iterable[NavdataOption] = (),
    *,
    vision_flag: int = 0,
    header: int = NAVDATA_HEADER,
    checksum: bool = True,
) -> bytes:
    """Encode a navdata packet: header, ``options`` in order, then the checksum option.

    ``state`` is the 32-bit state word, ``sequence`` the uint32 packet counter. Demo mode is
    ``options=[NavdataDemo(...)]`` with :attr:`DroneState.NAVDATA_DEMO` in ``state``; full mode
    adds more options; bootstrap mode sends none. Raises :class:`ValueError` for out-of-range
    fields or a packet over :data:`NAVDATA_MAX_SIZE` bytes. This is a faithful codec: it
    encodes whatever options it is given, tag 27 included (the emulated drone's
    :class:`DroneSession <protocols.ardrone.drone.DroneSession>` is what refuses to send it).
    """
    for name, v in (("state", int(state)), ("sequence", sequence), ("vision_flag", vision_flag)):
        _int(name, v, "I")
    if header not in (NAVDATA_HEADER, NAVDATA_HEADER2):
        raise ValueError(f"bad header magic 0x{header:08x}")
    out = bytearray(_HEADER.pack(header, int(state), sequence, vision_flag))
    for opt in options:
        out += opt.encode()
    if checksum:
        cks = navdata_checksum(out)
        out += _OPT.pack(OptionTag.CHECKSUM, CHECKSUM_SIZE) + _U32.pack(cks)
    if len(out) > NAVDATA_MAX_SIZE:
        raise ValueError(f"navdata packet of {len(out)} bytes exceeds {NAVDATA_MAX_SIZE}")
    return bytes(out)
