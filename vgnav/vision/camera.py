"""Pinhole camera with radtan distortion, frustum culling and body->camera mounts.

Frames: camera axes are OpenCV (x right, y down, z forward); pixel (0, 0) is the
centre of the top-left pixel. ``project`` maps a point in the camera frame to
distorted pixels, ``unproject`` inverts it to a ray with z = 1. The distortion
is OpenCV's radial-tangential model with (k1, k2, p1, p2), the EuRoC ``radtan``
model written in ``cam0/sensor.yaml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import CameraInfo

__all__ = ["PinholeCamera", "forward_body_T_cam", "nadir_body_T_cam", "ALTA8_FOV_H_DEG",
           "ALTA8_FOV_V_DEG", "ALTA8_RESOLUTION"]

ALTA8_RESOLUTION = (4096, 2160)
"""The VAL paper's RED camera resolution (width, height) [px]."""
ALTA8_FOV_H_DEG = 84.0
ALTA8_FOV_V_DEG = 44.3


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics, radtan distortion and culling planes.

    Attributes:
        width, height: image size [px].
        fx, fy: focal lengths [px]. cx, cy: principal point [px].
        dist: radtan (k1, k2, p1, p2), OpenCV order.
        near, far: culling planes along the optical axis [m].
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    near: float = 1.0
    far: float = 4000.0

    def __post_init__(self) -> None:
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise VgnavError(f"camera size must be positive, got {self.width}x{self.height}")
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(math.isfinite(v) for v in vals) or self.fx <= 0 or self.fy <= 0:
            raise VgnavError(f"camera intrinsics must be finite with positive focal lengths, got {vals}")
        if len(self.dist) != 4 or not all(math.isfinite(d) for d in self.dist):
            raise VgnavError(f"radtan distortion needs 4 finite coefficients, got {self.dist}")
        if not (0.0 < self.near < self.far):
            raise VgnavError(f"camera planes need 0 < near < far, got near={self.near} far={self.far}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))

    # -- construction ---------------------------------------------------------
    @classmethod
    def from_fov(cls, width: int, height: int, fov_h_deg: float, fov_v_deg: float | None = None,
                 dist: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                 near: float = 1.0, far: float = 4000.0) -> PinholeCamera:
        """Camera from its resolution and field of view (principal point at the image centre).

        Args:
            width, height: image size [px].
            fov_h_deg: full horizontal field of view [deg], in (0, 180).
            fov_v_deg: full vertical field of view [deg]; None = square pixels.
        """
        if not (0.0 < fov_h_deg < 180.0) or (fov_v_deg is not None and not 0.0 < fov_v_deg < 180.0):
            raise VgnavError(f"field of view must be in (0, 180) deg, got {fov_h_deg}, {fov_v_deg}")
        fx = 0.5 * width / math.tan(math.radians(fov_h_deg) / 2.0)
        fy = fx if fov_v_deg is None else 0.5 * height / math.tan(math.radians(fov_v_deg) / 2.0)
        return cls(int(width), int(height), fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, dist, near, far)

    @classmethod
    def from_info(cls, info: CameraInfo, near: float = 1.0, far: float = 4000.0) -> PinholeCamera:
        """Camera from EuRoC calibration (``cam0/sensor.yaml``)."""
        w, h = info.resolution
        fu, fv, cu, cv = info.intrinsics
        return cls(int(w), int(h), float(fu), float(fv), float(cu), float(cv), tuple(info.distortion), near, far)

    def to_info(self, rate_hz: float, body_T_cam: np.ndarray) -> CameraInfo:
        """EuRoC calibration record of this camera."""
        return CameraInfo(resolution=(self.width, self.height), intrinsics=(self.fx, self.fy, self.cx, self.cy),
                          distortion=self.dist, rate_hz=float(rate_hz), body_T_cam=np.asarray(body_T_cam, float))

    def scaled(self, factor: float) -> PinholeCamera:
        """Same optics at ``factor`` times the resolution (pixel-centre convention kept)."""
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        return PinholeCamera(w, h, self.fx * factor, self.fy * factor, (self.cx + 0.5) * factor - 0.5,
                             (self.cy + 0.5) * factor - 0.5, self.dist, self.near, self.far)

    # -- matrices ---------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """(4,) distortion for OpenCV calls."""
        return np.asarray(self.dist, float)

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.dist)

    # -- distortion on normalised coordinates -------------------------------------
    def distort(self, xn: np.ndarray) -> np.ndarray:
        """Normalised undistorted (N, 2) -> normalised distorted (N, 2)."""
        k1, k2, p1, p2 = self.dist
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def distort_jacobian(self, xn: np.ndarray) -> np.ndarray:
        """d(distorted)/d(undistorted), (N, 2, 2)."""
        k1, k2, p1, p2 = self.dist
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        drad = k1 + 2.0 * k2 * r2  # d radial / d r2
        J = np.empty(xn.shape[:-1] + (2, 2))
        J[..., 0, 0] = radial + x * drad * 2 * x + 2 * p1 * y + p2 * 6 * x
        J[..., 0, 1] = x * drad * 2 * y + 2 * p1 * x + p2 * 2 * y
        J[..., 1, 0] = y * drad * 2 * x + p1 * 2 * x + 2 * p2 * y
        J[..., 1, 1] = radial + y * drad * 2 * y + p1 * 6 * y + 2 * p2 * x
        return J

    def undistort(self, xd: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Normalised distorted -> undistorted by Gauss-Newton (exact to ~1e-12 for mild lenses)."""
        xd = np.asarray(xd, float)
        if not self.has_distortion:
            return xd.copy()
        xn = xd.copy()
        for _ in range(iterations):
            r = self.distort(xn) - xd
            if np.max(np.abs(r), initial=0.0) < 1e-13:
                break
            J = self.distort_jacobian(xn)
            xn = xn - np.linalg.solve(J, r[..., None])[..., 0]
        return xn

    # -- projection ------------------------------------------------------------------
    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Points in the camera frame (N, 3) [m] -> distorted pixels (N, 2). Needs z > 0."""
        p = np.asarray(p_cam, float)
        xn = p[..., :2] / p[..., 2:3]
        xd = self.distort(xn) if self.has_distortion else xn
        return np.stack([self.fx * xd[..., 0] + self.cx, self.fy * xd[..., 1] + self.cy], axis=-1)

    def project_jacobian(self, p_cam: np.ndarray) -> np.ndarray:
        """d(pixel)/d(p_cam), (N, 2, 3)."""
        p = np.asarray(p_cam, float)
        z = p[..., 2]
        xn = p[..., :2] / z[..., None]
        dxn = np.zeros(p.shape[:-1] + (2, 3))
        dxn[..., 0, 0] = 1.0 / z
        dxn[..., 1, 1] = 1.0 / z
        dxn[..., 0, 2] = -xn[..., 0] / z
        dxn[..., 1, 2] = -xn[..., 1] / z
        if self.has_distortion:
            dxn = self.distort_jacobian(xn) @ dxn
        return np.diag([self.fx, self.fy]) @ dxn

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> rays (N, 3) in the camera frame with z = 1."""
        uv = np.asarray(uv, float)
        xd = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], axis=-1)
        xn = self.undistort(xd)
        return np.concatenate([xn, np.ones(xn.shape[:-1] + (1,))], axis=-1)

    def in_view(self, p_cam: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(N,) True where near <= z <= far and the projection lies in the image (inset by margin_px)."""
        p = np.asarray(p_cam, float).reshape(-1, 3)
        ok = (p[:, 2] >= self.near) & (p[:, 2] <= self.far)
        uv = np.full((p.shape[0], 2), np.nan)
        if ok.any():
            uv[ok] = self.project(p[ok])
        with np.errstate(invalid="ignore"):
            ok &= (uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= self.width - 0.5 - margin_px)
            ok &= (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= self.height - 0.5 - margin_px)
        return ok


def _mount(body_R_cam: np.ndarray, offset_body) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = body_R_cam
    T[:3, 3] = np.asarray(offset_body, float)
    return T


def forward_body_T_cam(pitch_deg: float = -5.0, offset_body=(0.0, 0.0, -0.43)) -> np.ndarray:
    """Forward-looking camera in the body (FLU) frame, pitched by ``pitch_deg`` (negative = down).

    Default: the Alta8 mount of the VAL paper (0.43 m below the centre of mass, pitched down 5 deg).
    Camera z = body forward rotated down by -pitch, camera x = body right (-y).
    """
    a = math.radians(-pitch_deg)
    c, s = math.cos(a), math.sin(a)
    z_c = np.array([c, 0.0, -s])
    x_c = np.array([0.0, -1.0, 0.0])
    y_c = np.cross(z_c, x_c)
    return _mount(np.column_stack([x_c, y_c, z_c]), offset_body)


def nadir_body_T_cam(offset_body=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Downward camera: camera z = body -z, image x = body -y (right), image top = body forward."""
    x_c = np.array([0.0, -1.0, 0.0])
    z_c = np.array([0.0, 0.0, -1.0])
    y_c = np.cross(z_c, x_c)
    return _mount(np.column_stack([x_c, y_c, z_c]), offset_body)
