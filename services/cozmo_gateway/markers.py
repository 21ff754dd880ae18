"""Where the ArUco markers are: the map that ties camera detections to the world frame.

World frame: metres, X and Y on the floor, Z up (as in ``pcm_lib.geometry``).  A marker
is a flat square; its pose is a 4x4 transform from the marker's own frame to the world.
The marker frame is OpenCV's ArUco convention (x to the right and y up as seen from the
front, z out of the printed face, origin at the centre), so the four corners come out in
the order ``cv2.aruco`` reports them: top-left, top-right, bottom-right, bottom-left.

Most markers stand vertically (on a board, a wall, a cube face); for those the map takes
the centre and ``yaw``: the direction the printed face looks at, i.e. its outward normal
(cos yaw, sin yaw, 0).  A robot squarely facing such a marker has heading yaw + pi.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..runtime.toml_file import load_toml

DEFAULT_DICTIONARY = "DICT_4X4_50"


class MarkerMapError(ValueError):
    """A marker map that cannot be trusted; the message starts with the offending field."""


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined dictionary called ``name`` (e.g. 'DICT_4X4_50')."""
    code = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        raise MarkerMapError(f"dictionary: unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(code)


def dictionary_size(dictionary: cv2.aruco.Dictionary) -> int:
    return int(dictionary.bytesList.shape[0])


def standing_transform(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """Marker -> world for a vertical marker centred at (x, y, z) whose face looks along yaw."""
    normal = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(up, normal)  # a viewer facing -normal has this on their right
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = right, up, normal, (x, y, z)
    return t


def local_corners(side_m: float) -> np.ndarray:
    """(4, 3) corners in the marker frame, ArUco order (TL, TR, BR, BL); also IPPE_SQUARE's order."""
    h = side_m / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class MarkerPose:
    """One marker: id, side length and marker -> world transform."""

    marker_id: int
    side_m: float
    transform: np.ndarray  # (4, 4) marker frame -> world

    @classmethod
    def standing(cls, marker_id: int, side_m: float, x: float, y: float, z: float, yaw: float) -> "MarkerPose":
        return cls(marker_id, side_m, standing_transform(x, y, z, yaw))

    @property
    def centre(self) -> np.ndarray:
        return self.transform[:3, 3].copy()

    @property
    def normal(self) -> np.ndarray:
        return self.transform[:3, 2].copy()

    def corners_world(self, margin_m: float = 0.0) -> np.ndarray:
        """(4, 3) world corners, TL, TR, BR, BL; ``margin_m`` grows the square (quiet zone)."""
        local = local_corners(self.side_m + 2.0 * margin_m)
        return local @ self.transform[:3, :3].T + self.transform[:3, 3]


class MarkerMap:
    """Marker id -> MarkerPose, plus the dictionary the ids belong to."""

    def __init__(self, markers: Iterable[MarkerPose], dictionary: str = DEFAULT_DICTIONARY):
        self.dictionary_name = dictionary
        self.dictionary = aruco_dictionary(dictionary)
        size = dictionary_size(self.dictionary)
        self._markers: dict[int, MarkerPose] = {}
        for m in markers:
            if m.marker_id in self._markers:
                raise MarkerMapError(f"id: duplicate marker id {m.marker_id}")
            if not 0 <= m.marker_id < size:
                raise MarkerMapError(f"id: {m.marker_id} is outside {dictionary} (0..{size - 1})")
            if not (m.side_m > 0 and math.isfinite(m.side_m)):
                raise MarkerMapError(f"side_m: must be a positive length, got {m.side_m!r}")
            _check_rigid(m.transform, "transform")
            self._markers[m.marker_id] = m

    @classmethod
    def standing(
        cls,
        side_m: float,
        placements: Iterable[tuple[int, float, float, float, float]],
        dictionary: str = DEFAULT_DICTIONARY,
    ) -> "MarkerMap":
        """Map of vertical markers from (id, x, y, z, yaw_rad) tuples, all of side ``side_m``."""
        return cls([MarkerPose.standing(i, side_m, x, y, z, yaw) for i, x, y, z, yaw in placements], dictionary)

    @classmethod
    def from_toml(cls, path: str | Path) -> "MarkerMap":
        """The map of a marker-map file; a MarkerMapError names the file, the field and the problem."""
        return load_toml(path, cls.from_dict, MarkerMapError, "marker map")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "MarkerMap":
        """Build from the parsed TOML layout (see marker_map.example.toml); errors name the field."""
        allowed = {"dictionary", "side_m", "markers"}
        for key in data:
            if key not in allowed:
                raise MarkerMapError(f"{key}: unknown field (expected one of {sorted(allowed)})")
        dictionary = data.get("dictionary", DEFAULT_DICTIONARY)
        if not isinstance(dictionary, str):
            raise MarkerMapError(f"dictionary: expected a name such as 'DICT_4X4_50', got {dictionary!r}")
        size = dictionary_size(aruco_dictionary(dictionary))
        if "side_m" not in data:
            raise MarkerMapError("side_m: missing (the printed marker side, black square only, in metres)")
        side_m = _length(data["side_m"], "side_m")
        entries = data.get("markers")
        if entries is None:
            raise MarkerMapError("markers: missing (a list of [[markers]] tables)")
        if not isinstance(entries, list):
            raise MarkerMapError(f"markers: expected a list of tables, got {type(entries).__name__}")
        seen: dict[int, int] = {}
        poses = []
        for k, entry in enumerate(entries):
            where = f"markers[{k}]"
            if not isinstance(entry, Mapping):
                raise MarkerMapError(f"{where}: expected a table, got {entry!r}")
            known = {"id", "x", "y", "z", "yaw_deg", "side_m", "transform"}
            for key in entry:
                if key not in known:
                    raise MarkerMapError(f"{where}.{key}: unknown field (expected one of {sorted(known)})")
            if "id" not in entry:
                raise MarkerMapError(f"{where}.id: missing")
            mid = entry["id"]
            if isinstance(mid, bool) or not isinstance(mid, int):
                raise MarkerMapError(f"{where}.id: expected an integer, got {mid!r}")
            if not 0 <= mid < size:
                raise MarkerMapError(f"{where}.id: {mid} is outside {dictionary} (0..{size - 1})")
            if mid in seen:
                raise MarkerMapError(f"{where}.id: duplicate id {mid} (also markers[{seen[mid]}])")
            seen[mid] = k
            side = _length(entry["side_m"], f"{where}.side_m") if "side_m" in entry else side_m
            if "transform" in entry:
                clash = [f for f in ("x", "y", "z", "yaw_deg") if f in entry]
                if clash:
                    raise MarkerMapError(f"{where}.{clash[0]}: give either transform or x, y, z, yaw_deg, not both")
                transform = _matrix(entry["transform"], f"{where}.transform")
            else:
                vals = {f: _number(entry, f, where) for f in ("x", "y", "z", "yaw_deg")}
                if not -360.0 <= vals["yaw_deg"] <= 360.0:
                    raise MarkerMapError(f"{where}.yaw_deg: {vals['yaw_deg']} is outside [-360, 360] (degrees, not radians?)")
                transform = standing_transform(vals["x"], vals["y"], vals["z"], math.radians(vals["yaw_deg"]))
            poses.append(MarkerPose(mid, side, transform))
        return cls(poses, dictionary)

    def __contains__(self, marker_id: object) -> bool:
        return marker_id in self._markers

    def __getitem__(self, marker_id: int) -> MarkerPose:
        return self._markers[marker_id]

    def __iter__(self) -> Iterator[MarkerPose]:
        return iter(self._markers.values())

    def __len__(self) -> int:
        return len(self._markers)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self._markers)

    def corners_world(self, marker_id: int) -> np.ndarray:
        """(4, 3) world corners of the black square, in the order the detector reports them."""
        return self._markers[marker_id].corners_world()


def marker_image(dictionary: cv2.aruco.Dictionary | str, marker_id: int, side_px: int, quiet_zone_px: int = 0) -> np.ndarray:
    """uint8 image of one marker (black square of ``side_px``) inside a white quiet zone.

    The quiet zone matters: the detector finds the black square by its contrast with
    what surrounds it, so a printed marker needs white paper around it.
    """
    if isinstance(dictionary, str):
        dictionary = aruco_dictionary(dictionary)
    img = cv2.aruco.generateImageMarker(dictionary, int(marker_id), int(side_px), borderBits=1)
    if quiet_zone_px > 0:
        img = cv2.copyMakeBorder(img, *(int(quiet_zone_px),) * 4, cv2.BORDER_CONSTANT, value=255)
    return img


def _number(entry: Mapping[str, Any], field: str, where: str) -> float:
    if field not in entry:
        raise MarkerMapError(f"{where}.{field}: missing")
    v = entry[field]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise MarkerMapError(f"{where}.{field}: expected a finite number, got {v!r}")
    return float(v)


def _length(v: Any, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise MarkerMapError(f"{field}: expected a positive length in metres, got {v!r}")
    if v > 2.0:
        raise MarkerMapError(f"{field}: {v} m is implausibly large (metres, not millimetres?)")
    return float(v)


def _matrix(v: Any, field: str) -> np.ndarray:
    try:
        m = np.array(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MarkerMapError(f"{field}: expected a 4x4 array of numbers") from exc
    if m.shape != (4, 4):
        raise MarkerMapError(f"{field}: expected a 4x4 array, got shape {m.shape}")
    _check_rigid(m, field)
    return m


def _check_rigid(m: np.ndarray, field: str) -> None:
    """Reject non-rigid transforms: a scaled or sheared marker would silently bias every pose."""
    m = np.asarray(m, dtype=float)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise MarkerMapError(f"{field}: expected a finite 4x4 matrix")
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0 or not np.allclose(m[3], [0, 0, 0, 1]):
        raise MarkerMapError(f"{field}: not a rigid transform (rotation must be orthonormal, det +1, last row 0 0 0 1)")
