"""Cozmo's camera, simulated: renders what a ``CameraModel`` would see of a marker map.

The same ``CameraModel`` (``geometry.py``) is used to render frames and to localise from
them, so the tests exercise detection, pose solving and the robot/camera mounting end to
end; what they cannot check is whether the nominal numbers match a given physical robot.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry import CameraModel
from ..markers import MarkerMap, marker_image


class SimCamera:
    """Renders what the camera of a robot would see of a marker map.

    Drawn at ``supersample`` times the resolution and area-averaged down, so marker edges
    are anti-aliased like a real lens would blur them (hard pixel-snapped edges would make
    sub-pixel corner refinement look worse, or better, than on real frames).
    """

    def __init__(self, model: CameraModel | None = None, supersample: int = 4, quiet_zone: float = 0.25,
                 texture_module_px: int = 40):
        self.model = model or CameraModel()
        self.supersample = int(supersample)
        self.quiet_zone = float(quiet_zone)  # white margin, as a fraction of the marker side
        self.texture_module_px = int(texture_module_px)
        self._textures: dict[tuple[str, int], np.ndarray] = {}
        self._grid_key: tuple | None = None
        self._grid: tuple[np.ndarray, np.ndarray] = (np.empty(0), np.empty(0))

    def camera_pose(self, robot_pose, head_angle: float) -> tuple[np.ndarray, np.ndarray]:
        return self.model.camera_pose(robot_pose, head_angle)

    def _texture(self, marker_map: MarkerMap, marker_id: int) -> np.ndarray:
        key = (marker_map.dictionary_name, marker_id)
        if key not in self._textures:
            modules = marker_map.dictionary.markerSize + 2
            side_px = modules * self.texture_module_px
            quiet = int(round(self.quiet_zone * side_px))
            self._textures[key] = marker_image(marker_map.dictionary, marker_id, side_px, quiet)
        return self._textures[key]

    def render(self, marker_map: MarkerMap, robot_pose, head_angle: float, rng: np.random.Generator,
               jpeg_quality: int | None = 50, blur: bool | float = True, noise_sigma: float = 2.0) -> np.ndarray:
        """uint8 (height, width) greyscale frame of ``marker_map`` from ``robot_pose``.

        ``blur``: True for the default lens blur (sigma 0.7 px), a float for another sigma,
        False for none.  ``jpeg_quality``: None to skip the JPEG round trip (Cozmo streams JPEG).
        """
        m = self.model
        s = self.supersample
        R, t = m.camera_pose(robot_pose, head_angle)
        centre = -R.T @ t
        W, H = m.width * s, m.height * s
        canvas = self._background(head_angle, rng)
        canvas = cv2.resize(canvas, (W, H), interpolation=cv2.INTER_LINEAR)

        drawn = []
        for mk in marker_map:
            margin = self.quiet_zone * mk.side_m
            corners = mk.corners_world(margin)
            if float(np.dot(mk.normal, centre - mk.centre)) <= 0.0:
                continue  # seen from behind
            uv, z = m.project(corners, R, t)
            if np.any(z < 0.02):
                continue  # behind (or in) the camera: a homography would fold it
            if uv[:, 0].max() < 0 or uv[:, 0].min() > m.width or uv[:, 1].max() < 0 or uv[:, 1].min() > m.height:
                continue
            drawn.append((float(np.linalg.norm(mk.centre - centre)), mk.marker_id, uv))
        for _, mid, uv in sorted(drawn, reverse=True):  # far first: near markers occlude
            tex = self._texture(marker_map, mid)
            n = tex.shape[0]
            src = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]], np.float32)
            dst = (uv * s + (s - 1) / 2.0).astype(np.float32)  # low-res pixel centre -> high-res coordinates
            x0, y0 = (max(0, int(math.floor(v)) - 1) for v in dst.min(axis=0))
            x1, y1 = min(W, int(math.ceil(dst[:, 0].max())) + 2), min(H, int(math.ceil(dst[:, 1].max())) + 2)
            if x1 <= x0 or y1 <= y0:
                continue
            shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            Hm = shift @ cv2.getPerspectiveTransform(src, dst)
            roi = canvas[y0:y1, x0:x1].copy()  # warp only the marker's bounding box
            cv2.warpPerspective(tex, Hm, (x1 - x0, y1 - y0), dst=roi, flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_TRANSPARENT)
            canvas[y0:y1, x0:x1] = roi

        return self._finish(canvas, rng, jpeg_quality, blur, noise_sigma)

    def render_sheet(self, texture: np.ndarray, size_m: tuple[float, float], R: np.ndarray, t: np.ndarray,
                     rng: np.random.Generator, head_angle: float = 0.0, jpeg_quality: int | None = 50,
                     blur: bool | float = True, noise_sigma: float = 2.0) -> np.ndarray:
        """uint8 frame of one flat printed sheet (a ChArUco board, markers on a page), lens distortion included.

        ``texture`` spans ``size_m`` = (width, height) metres of the sheet's plane: x along its
        columns, y along its rows, z into the paper (OpenCV's board convention); (R, t) is
        sheet -> camera.  Unlike ``render``, which is pinhole only, this applies the model's
        ``dist`` (a calibration needs distorted frames to be tested).  ``head_angle`` only
        places the background's horizon.  Same supersampling, blur, noise and JPEG as ``render``.
        """
        m, s = self.model, self.supersample
        canvas = cv2.resize(self._background(head_angle, rng), (m.width * s, m.height * s),
                            interpolation=cv2.INTER_LINEAR)
        self._draw_sheet(canvas, texture, size_m, np.asarray(R, float), np.asarray(t, float).reshape(3))
        return self._finish(canvas, rng, jpeg_quality, blur, noise_sigma)

    def _ideal_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted low-res pixel coordinates of every supersampled pixel (cached: pose-independent)."""
        m, s = self.model, self.supersample
        key = (m, s)
        if self._grid_key != key:
            ys, xs = np.mgrid[0 : m.height * s, 0 : m.width * s].astype(np.float64)
            pts = np.stack([(xs - (s - 1) / 2.0) / s, (ys - (s - 1) / 2.0) / s], axis=-1)
            if np.any(m.dist_coeffs != 0):
                crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
                und = cv2.undistortPoints(pts.reshape(-1, 1, 2), m.K, m.dist_coeffs, P=m.K, criteria=crit)
                pts = und.reshape(pts.shape)
            self._grid, self._grid_key = (pts[..., 0], pts[..., 1]), key
        return self._grid

    def _draw_sheet(self, canvas: np.ndarray, texture: np.ndarray, size_m, R: np.ndarray, t: np.ndarray) -> None:
        """Inverse mapping: each supersampled pixel -> its ideal ray -> the sheet -> a texel."""
        m = self.model
        th, tw = texture.shape[:2]
        w, h = (float(v) for v in size_m)
        corners = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], float) @ R.T + t
        if np.any(corners[:, 2] < 0.02):
            return  # behind (or in) the camera
        # texel (u, v), centres at integers -> sheet (X, Y) -> ideal low-res pixel
        A = np.array([[w / tw, 0.0, 0.5 * w / tw], [0.0, h / th, 0.5 * h / th], [0.0, 0.0, 1.0]])
        G = m.K @ np.column_stack([R[:, 0], R[:, 1], t])
        # area-filter a strongly minified texture first (a mip level), as the lens would
        quad = corners[:, :2] / corners[:, 2:] * [m.fx, m.fy] * self.supersample
        area = 0.5 * abs(float(np.dot(quad[:, 0], np.roll(quad[:, 1], -1)) - np.dot(quad[:, 1], np.roll(quad[:, 0], -1))))
        level = 0
        while (tw * th) / max(area, 1.0) > 4.0 ** (level + 1) and min(tw, th) >> (level + 1) >= 8:
            level += 1
        tex = texture
        for _ in range(level):
            tex = cv2.pyrDown(tex)
        scale = np.diag([tex.shape[1] / tw, tex.shape[0] / th, 1.0])
        scale[:2, 2] = 0.5 * np.diag(scale)[:2] - 0.5
        Hinv = scale @ np.linalg.inv(G @ A)
        gx, gy = self._ideal_grid()
        a = Hinv[0, 0] * gx + Hinv[0, 1] * gy + Hinv[0, 2]
        b = Hinv[1, 0] * gx + Hinv[1, 1] * gy + Hinv[1, 2]
        c = Hinv[2, 0] * gx + Hinv[2, 1] * gy + Hinv[2, 2]
        ahead = c > 1e-12  # the ray meets the sheet's plane in front of the camera
        c = np.where(ahead, c, 1.0)
        mapx = np.where(ahead, a / c, -10.0).astype(np.float32)
        mapy = np.where(ahead, b / c, -10.0).astype(np.float32)
        cv2.remap(tex, mapx, mapy, cv2.INTER_LINEAR, dst=canvas, borderMode=cv2.BORDER_TRANSPARENT)

    def _finish(self, canvas: np.ndarray, rng: np.random.Generator, jpeg_quality: int | None,
                blur: bool | float, noise_sigma: float) -> np.ndarray:
        """Supersampled canvas -> a Cozmo frame: area-average down, lens blur, sensor noise, JPEG."""
        m = self.model
        img = cv2.resize(canvas, (m.width, m.height), interpolation=cv2.INTER_AREA).astype(np.float32)
        sigma = 0.7 if blur is True else float(blur or 0.0)
        if sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
        if noise_sigma > 0:
            img = img + rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        if jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            assert ok
            img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        return img

    def _background(self, head_angle: float, rng: np.random.Generator) -> np.ndarray:
        """Floor below the horizon, a darker wall above, with soft low-frequency shading."""
        m = self.model
        horizon = m.cy + m.fy * math.tan(head_angle)  # image row of horizontal rays
        rows = np.arange(m.height, dtype=np.float32)[:, None]
        base = np.where(rows > horizon, 120.0, 95.0) * np.ones((1, m.width), np.float32)
        shade = cv2.resize(rng.normal(0.0, 8.0, (4, 5)).astype(np.float32), (m.width, m.height),
                           interpolation=cv2.INTER_CUBIC)
        return np.clip(base + shade, 0, 255).astype(np.uint8)


def render(marker_map: MarkerMap, robot_pose, head_angle: float, rng: np.random.Generator,
           jpeg_quality: int | None = 50, blur: bool | float = True, noise_sigma: float = 2.0,
           camera: CameraModel | None = None) -> np.ndarray:
    """One frame from a default (or given) camera; see ``SimCamera.render``."""
    return SimCamera(camera).render(marker_map, robot_pose, head_angle, rng, jpeg_quality, blur, noise_sigma)
