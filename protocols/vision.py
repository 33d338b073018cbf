"""The AR.Drone's cameras and the floor's tag map: pure geometry, shared by the SITL's renderer and the
``tags://`` position source (both read the same two files, ``cameras.toml`` and ``tags.toml``).

Frames (see ``docs/cameras.md``):

* world: the paper's frame, x forward, y left, z up, origin at the take-off point, in metres;
* body: x forward (the front camera's side), y left, z up. Its rotation from the reported attitude
  ``(phi, theta, psi)`` is :func:`body_to_world`: ``Rz(psi) @ Ry(theta) @ Rx(-phi)`` (positive pitch tilts
  the thrust to +x; positive roll moves to +y, so the right-handed body roll is ``-phi``, as the 6-DOF
  plant has it);
* camera: OpenCV's, x right, y down, z along the optical axis. A camera's mounting is the rotation of
  its axes into the body frame (``R_bc``: its columns are the camera's x, y, z in body coordinates) and
  the position of its optical centre in the body frame.

Tags lie in a plane; a tag's own frame has x to its right and y to its top as printed (seen from above,
z out of the floor), and its four corners are in OpenCV's ArUco order: top-left, top-right,
bottom-right, bottom-left.

Nothing here reads a file: :func:`camera_models` and :func:`tag_map` take the parsed TOML tables (the
callers load them), so every error names the key as a ``ValueError`` the caller prefixes with its file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

CAMERAS = ("front", "bottom")
"""The AR.Drone 2.0's cameras, in the SDK's ``video:video_channel`` order (0 front, 1 bottom)."""

TAG_FAMILIES = {
    "apriltag_16h5": "DICT_APRILTAG_16h5",
    "apriltag_25h9": "DICT_APRILTAG_25h9",
    "apriltag_36h10": "DICT_APRILTAG_36h10",
    "apriltag_36h11": "DICT_APRILTAG_36h11",
    "aruco_4x4_50": "DICT_4X4_50",
    "aruco_4x4_250": "DICT_4X4_250",
    "aruco_5x5_250": "DICT_5X5_250",
    "aruco_6x6_250": "DICT_6X6_250",
}
"""Tag families a map may name -> OpenCV's ``cv2.aruco`` dictionary constant."""

_MOUNTINGS: dict[str, tuple[tuple[float, float, float], ...]] = {
    # columns of R_bc: the camera's x (right), y (down), z (optical axis) in body coordinates
    "forward": ((0.0, -1.0, 0.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)),
    "down": ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, -1.0)),  # the image's top toward the nose
}
MOUNTINGS = tuple(_MOUNTINGS)
"""The mountings a camera may name: ``forward`` (optical axis along body x) and ``down`` (along body -z,
the image's top toward the front)."""


def rot_x(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def body_to_world(phi: float, theta: float, psi: float) -> NDArray[np.float64]:
    """The body frame's axes in world coordinates, from the reported attitude [rad] (module docstring)."""
    return rot_z(psi) @ rot_y(theta) @ rot_x(-phi)


def attitude_from_rotation(R: NDArray[np.float64]) -> tuple[float, float, float]:
    """Inverse of :func:`body_to_world`: (phi, theta, psi) [rad] of a body-to-world rotation."""
    theta = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    psi = math.atan2(float(R[1, 0]), float(R[0, 0]))
    phi_b = math.atan2(float(R[2, 1]), float(R[2, 2]))
    return -phi_b, theta, psi


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with radial-tangential distortion (OpenCV's model) and its mounting.

    width, height: [px] of the streamed image; fx, fy, cx, cy: [px] intrinsics of that image;
    distortion: (k1, k2, p1, p2, k3); R_bc: camera axes in body coordinates (module docstring);
    offset: [m] optical centre in the body frame."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]
    R_bc: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    offset: tuple[float, float, float]

    @property
    def K(self) -> NDArray[np.float64]:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> NDArray[np.float64]:
        return np.array(self.distortion, dtype=float)

    @property
    def rotation_bc(self) -> NDArray[np.float64]:
        """R_bc as an array (camera-to-body rotation)."""
        return np.array(self.R_bc, dtype=float)

    def camera_to_world(self, position: tuple[float, float, float] | NDArray[np.float64],
                        attitude: tuple[float, float, float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(R_wc, t_wc): the camera's axes and optical centre in world coordinates, for a drone at
        ``position`` [m, world] with ``attitude`` (phi, theta, psi) [rad]."""
        R_wb = body_to_world(*attitude)
        return R_wb @ self.rotation_bc, np.asarray(position, dtype=float) + R_wb @ np.array(self.offset)

    def body_from_camera(self, R_wc: NDArray[np.float64], t_wc: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Inverse of :meth:`camera_to_world`: (R_wb, position [m, world]) of the body whose camera has
        pose (R_wc, t_wc)."""
        R_wb = R_wc @ self.rotation_bc.T
        return R_wb, t_wc - R_wb @ np.array(self.offset)

    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view [deg] of the undistorted model."""
        return (math.degrees(2 * math.atan(self.width / (2 * self.fx))),
                math.degrees(2 * math.atan(self.height / (2 * self.fy))))


@dataclass(frozen=True)
class Tag:
    """One tag of the map: its id, centre [m, world] and yaw [rad] (its x axis from the world's x)."""

    id: int
    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0

    def corners(self, size: float) -> NDArray[np.float64]:
        """The 4x3 world coordinates of its corners (top-left, top-right, bottom-right, bottom-left)."""
        h = size / 2.0
        local = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        xy = local @ np.array([[c, s], [-s, c]]) + np.array([self.x, self.y])
        return np.column_stack([xy, np.full(4, self.z)])


@dataclass(frozen=True)
class TagMap:
    """The tags on the floor: ``family`` (a key of :data:`TAG_FAMILIES`), ``size`` [m] the black
    square's edge, and the tags by id."""

    family: str
    size: float
    tags: tuple[Tag, ...]

    def by_id(self) -> dict[int, Tag]:
        return {t.id: t for t in self.tags}

    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] of the tags' centres."""
        xs = [t.x for t in self.tags]
        ys = [t.y for t in self.tags]
        return min(xs), max(xs), min(ys), max(ys)


def _num(table: Mapping[str, Any], key: str, where: str, lo: float | None = None, hi: float | None = None,
         default: float | None = None) -> float:
    if key not in table:
        if default is None:
            raise ValueError(f"{where}.{key}: missing")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{where}.{key}: {v!r} is not a number")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{where}.{key}: {v} is outside [{lo}, {hi}]")
    return float(v)


def _whole(table: Mapping[str, Any], key: str, where: str, lo: float, hi: float) -> int:
    """:func:`_num` for a count or an id: a whole number (``1.7`` is refused, not taken for 1)."""
    v = _num(table, key, where, lo, hi)
    if v != int(v):
        raise ValueError(f"{where}.{key}: {table[key]!r} is not a whole number")
    return int(v)


def _tables(data: Mapping[str, Any], key: str) -> list[Mapping[str, Any]]:
    """The ``[[key]]`` tables of ``data`` (none when absent); a value of another shape (a number, a string, one
    ``[key]`` table instead of ``[[key]]`` ones) is refused naming the key."""
    v = data.get(key, [])
    if not isinstance(v, list):
        raise ValueError(f"{key}: want [[{key}]] tables, not {type(v).__name__} {v!r}")
    for i, t in enumerate(v):
        if not isinstance(t, Mapping):
            raise ValueError(f"{key}[{i}]: want a [[{key}]] table, not {t!r}")
    return v


def _vec(table: Mapping[str, Any], key: str, where: str, n: int, default: tuple[float, ...]) -> tuple[float, ...]:
    v = table.get(key, default)
    if (not isinstance(v, list | tuple) or len(v) != n
            or not all(isinstance(e, int | float) and not isinstance(e, bool) and math.isfinite(e) for e in v)):
        raise ValueError(f"{where}.{key}: want a list of {n} numbers, got {v!r}")
    return tuple(float(e) for e in v)


CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "distortion", "mounting", "offset")
CAMERA_LIMITS: dict[str, tuple[float, float]] = {"width": (16, 4096), "height": (16, 4096), "fx": (1.0, 1e5),
                                                 "fy": (1.0, 1e5), "cx": (0.0, 4096), "cy": (0.0, 4096)}
"""[px] the range each number of a ``cameras.toml`` table may take (cx, cy: also at most the width, height)."""
CAMERA_DEFAULTS = {"cx": "width / 2", "cy": "height / 2", "distortion": "[0, 0, 0, 0, 0]",
                   "mounting": '"forward" (front), "down" (bottom)', "offset": "[0, 0, 0]"}
"""What a ``cameras.toml`` key left out means (the others are required)."""
TAG_LIMITS: dict[str, tuple[float, float]] = {
    "map.size": (0.01, 5.0), "grid.first_id": (0, 1 << 16), "grid.nx": (1, 1000), "grid.ny": (1, 1000),
    "grid.spacing": (0.01, 100.0), "grid.yaw": (-360, 360), "tag.id": (0, 1 << 16), "tag.yaw": (-360, 360)}
"""The range of each bounded number of ``tags.toml`` (``grid.spacing`` is also at least ``map.size``)."""
TAG_DEFAULTS = {"map.family": '"apriltag_36h11"', "grid.z": "0", "grid.yaw": "0", "tag.z": "0", "tag.yaw": "0"}
"""What a ``tags.toml`` key left out means (the others are required)."""


def camera_model(name: str, table: Mapping[str, Any]) -> CameraModel:
    """One ``[NAME]`` table of ``cameras.toml`` -> :class:`CameraModel` (ValueError naming the key)."""
    where = name
    unknown = sorted(set(table) - set(CAMERA_KEYS))
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(CAMERA_KEYS)})")
    lim = CAMERA_LIMITS
    w = int(_num(table, "width", where, *lim["width"]))
    h = int(_num(table, "height", where, *lim["height"]))
    mounting = table.get("mounting", "forward" if name == "front" else "down")
    if mounting not in _MOUNTINGS:
        raise ValueError(f"{where}.mounting: {mounting!r}: want one of {', '.join(MOUNTINGS)}")
    cols = _MOUNTINGS[mounting]
    R_bc = tuple(tuple(cols[j][i] for j in range(3)) for i in range(3))
    dist = _vec(table, "distortion", where, 5, (0.0, 0.0, 0.0, 0.0, 0.0))
    return CameraModel(
        name=name, width=w, height=h,
        fx=_num(table, "fx", where, *lim["fx"]), fy=_num(table, "fy", where, *lim["fy"]),
        cx=_num(table, "cx", where, 0.0, w, default=w / 2.0), cy=_num(table, "cy", where, 0.0, h, default=h / 2.0),
        distortion=(dist[0], dist[1], dist[2], dist[3], dist[4]),
        R_bc=R_bc,  # type: ignore[arg-type]
        offset=_vec(table, "offset", where, 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
    )


def camera_models(data: Mapping[str, Any]) -> dict[str, CameraModel]:
    """The whole parsed ``cameras.toml``: a ``[front]`` and a ``[bottom]`` table."""
    unknown = sorted(set(data) - set(CAMERAS))
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown camera (known: {', '.join(CAMERAS)})")
    out = {}
    for name in CAMERAS:
        if name not in data or not isinstance(data[name], Mapping):
            raise ValueError(f"{name}: missing table")
        out[name] = camera_model(name, data[name])
    return out


TAG_MAP_KEYS = ("family", "size")
GRID_KEYS = ("first_id", "nx", "ny", "x0", "y0", "spacing", "z", "yaw")


def tag_map(data: Mapping[str, Any]) -> TagMap:
    """A parsed ``tags.toml`` -> :class:`TagMap`. ``[map]`` has ``family`` and ``size`` [m]; tags come
    from ``[[grid]]`` tables (``first_id``, ``nx``, ``ny``, ``x0``, ``y0``, ``spacing`` [m], optional ``z``,
    ``yaw``: ids row by row, x fastest) and ``[[tag]]`` tables (``id``, ``x``, ``y``, optional ``z``,
    ``yaw`` [deg]). An id used twice is an error."""
    unknown = sorted(set(data) - {"map", "grid", "tag"})
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown table (known: map, grid, tag)")
    m = data.get("map")
    if not isinstance(m, Mapping):
        raise ValueError("map: missing table")
    bad = sorted(set(m) - set(TAG_MAP_KEYS))
    if bad:
        raise ValueError(f"map.{bad[0]}: unknown key (known: {', '.join(TAG_MAP_KEYS)})")
    family = m.get("family", "apriltag_36h11")
    if not isinstance(family, str) or family not in TAG_FAMILIES:
        raise ValueError(f"map.family: {family!r}: want one of {', '.join(TAG_FAMILIES)}")
    lim = TAG_LIMITS
    size = _num(m, "size", "map", *lim["map.size"])
    tags: list[Tag] = []
    grids, singles = _tables(data, "grid"), _tables(data, "tag")
    for i, g in enumerate(grids):
        where = f"grid[{i}]"
        bad = sorted(set(g) - set(GRID_KEYS))
        if bad:
            raise ValueError(f"{where}.{bad[0]}: unknown key (known: {', '.join(GRID_KEYS)})")
        first = _whole(g, "first_id", where, *lim["grid.first_id"])
        nx, ny = _whole(g, "nx", where, *lim["grid.nx"]), _whole(g, "ny", where, *lim["grid.ny"])
        x0, y0 = _num(g, "x0", where), _num(g, "y0", where)
        spacing = _num(g, "spacing", where, max(size, lim["grid.spacing"][0]), lim["grid.spacing"][1])
        z = _num(g, "z", where, default=0.0)
        yaw = math.radians(_num(g, "yaw", where, *lim["grid.yaw"], default=0.0))
        tags += [Tag(first + j * nx + k, x0 + k * spacing, y0 + j * spacing, z, yaw)
                 for j in range(ny) for k in range(nx)]
    for i, one in enumerate(singles):
        where = f"tag[{i}]"
        bad = sorted(set(one) - {"id", "x", "y", "z", "yaw"})
        if bad:
            raise ValueError(f"{where}.{bad[0]}: unknown key (known: id, x, y, z, yaw)")
        tags.append(Tag(_whole(one, "id", where, *lim["tag.id"]), _num(one, "x", where), _num(one, "y", where),
                        _num(one, "z", where, default=0.0),
                        math.radians(_num(one, "yaw", where, *lim["tag.yaw"], default=0.0))))
    if not tags:
        raise ValueError("grid, tag: the map has no tags")
    seen: set[int] = set()
    for t in tags:
        if t.id in seen:
            raise ValueError(f"tag id {t.id}: used twice")
        seen.add(t.id)
    return TagMap(family=family, size=size, tags=tuple(tags))


__all__ = [
    "CAMERAS",
    "CAMERA_DEFAULTS",
    "CAMERA_LIMITS",
    "TAG_DEFAULTS",
    "TAG_LIMITS",
    "MOUNTINGS",
    "TAG_FAMILIES",
    "CameraModel",
    "Tag",
    "TagMap",
    "attitude_from_rotation",
    "body_to_world",
    "camera_model",
    "camera_models",
    "tag_map",
]
