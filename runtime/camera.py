"""Pinhole camera with OpenCV plumb-bob distortion and a mounting on the vehicle base.

Frames (REP-103): base and camera body are x forward, y left, z up; the optical frame is
z forward, x right, y down. Positive pitch tilts the camera down (a rotation about the body's
y axis, which points left, so "down" is a *positive* angle by the right-hand rule).
Everything is vectorised: points are (N, 3) arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Optical frame axes expressed in the camera body frame: x_opt = -y_body, y_opt = -z_body,
# z_opt = x_body.  Rows map body coordinates to optical coordinates.
BODY_TO_OPTICAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def resized_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """The intrinsics for the image resized by (sx, sy) as cv2.resize does it.  Pixel centres are
    at integer coordinates (OpenCV's convention, and the decoder's cell centres 16 j + 7.5), so
    pixel x of the resized image looks where (x + 0.5) / s - 0.5 did: the principal point moves
    to (c + 0.5) s - 0.5, not c s (0.25 px off at half size)."""
    k = np.array(K, dtype=float)
    k[0] *= sx
    k[1] *= sy
    k[0, 2] += 0.5 * sx - 0.5
    k[1, 2] += 0.5 * sy - 0.5
    return k


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll): the child frame's axes in the parent frame."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from unit quaternions (x, y, z, w); q is (4,) or (N, 4)."""
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    q = np.atleast_2d(q)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - z * w)
    r[:, 0, 2] = 2 * (x * z + y * w)
    r[:, 1, 0] = 2 * (x * y + z * w)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - x * w)
    r[:, 2, 0] = 2 * (x * z - y * w)
    r[:, 2, 1] = 2 * (y * z + x * w)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r[0] if single else r


def yaw_to_quat(yaw) -> np.ndarray:
    """Quaternions (x, y, z, w) of pure rotations about z; yaw is scalar or (N,)."""
    yaw = np.asarray(yaw, dtype=float)
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)


def quat_to_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (rotation about world z) of quaternions (x, y, z, w)."""
    q = np.atleast_2d(q)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class Camera:
    width: int
    height: int
    K: np.ndarray  # (3, 3) intrinsics
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))  # k1 k2 p1 p2 k3
    translation: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.0, 1.2]))  # body in base, m
    rpy: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.12, 0.0]))  # rad

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=float).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=float).reshape(5)
        self.translation = np.asarray(self.translation, dtype=float).reshape(3)
        self.rpy = np.asarray(self.rpy, dtype=float).reshape(3)

    # --- transforms -------------------------------------------------------------------
    @property
    def base_R_body(self) -> np.ndarray:
        return rpy_to_matrix(*self.rpy)

    def base_to_optical(self, pts_base: np.ndarray) -> np.ndarray:
        """(N, 3) points in the base frame -> (N, 3) in the optical frame."""
        body = (np.asarray(pts_base, dtype=float) - self.translation) @ self.base_R_body  # R^T p
        return body @ BODY_TO_OPTICAL.T

    def project_base(self, pts_base: np.ndarray):
        """Project base-frame points. Returns (uv (N, 2), valid (N,)): valid = in front and in image."""
        opt = self.base_to_optical(pts_base)
        z = opt[:, 2]
        front = z > 1e-3
        zs = np.where(front, z, 1.0)
        xn, yn = opt[:, 0] / zs, opt[:, 1] / zs
        xd, yd = self._distort(xn, yn)
        u = self.K[0, 0] * xd + self.K[0, 1] * yd + self.K[0, 2]
        v = self.K[1, 1] * yd + self.K[1, 2]
        uv = np.stack([u, v], axis=1)
        # pixel centres are at integers (resized_K), so the image spans -0.5 .. width - 0.5; open
        # at both ends, so a point and its mirror through the principal point are both in or
        # both out, and a point in rounds to a pixel of the image
        inside = (u > -0.5) & (u < self.width - 0.5) & (v > -0.5) & (v < self.height - 0.5)
        # past the radius where the distortion polynomial turns back, points far outside the
        # field of view fold into the image (KITTI's D_02: 55-60 degrees off-axis lands inside)
        in_model = xn * xn + yn * yn < self.max_undistorted_radius() ** 2
        return uv, front & inside & in_model

    def project_world(self, pts_world: np.ndarray, base_p: np.ndarray, base_q: np.ndarray):
        """Project world points seen from the base pose (position (3,), quaternion xyzw (4,))."""
        r = quat_to_matrix(base_q)
        pts_base = (np.asarray(pts_world, dtype=float) - np.asarray(base_p, dtype=float)) @ r
        return self.project_base(pts_base)

    def pixel_rays_base(self, uv: np.ndarray) -> np.ndarray:
        """Unit rays (N, 3) in the base frame through pixels (N, 2), undistorting first."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        if np.any(self.dist != 0):
            import cv2  # lazily: only distorted cameras need it

            und = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)
            xn, yn = und[:, 0], und[:, 1]
        else:
            yn = (uv[:, 1] - self.K[1, 2]) / self.K[1, 1]
            xn = (uv[:, 0] - self.K[0, 2] - self.K[0, 1] * yn) / self.K[0, 0]
        opt = np.stack([xn, yn, np.ones_like(xn)], axis=1)
        body = opt @ BODY_TO_OPTICAL  # optical -> body (inverse of an orthonormal matrix)
        rays = body @ self.base_R_body.T
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def pixel_to_ground(self, uv: np.ndarray):
        """Intersect pixel rays with the ground plane z = 0 of the base frame.

        Returns (points (N, 3), valid (N,)); valid is False for rays at or above the horizon.
        """
        rays = self.pixel_rays_base(uv)
        dz = rays[:, 2]
        valid = dz < -1e-6
        s = np.where(valid, -self.translation[2] / np.where(valid, dz, -1.0), np.nan)
        pts = self.translation + rays * s[:, None]
        return pts, valid

    def bearing_deg(self, u: float, v: float | None = None) -> float:
        """Horizontal bearing of the camera ray through pixel (u, v), degrees, left positive: the
        ray's direction in the base frame's axes, seen from the camera (not from the base origin
        behind it, which would need the point's range; the CAN frame carries the distance beside)."""
        v = self.K[1, 2] if v is None else v
        ray = self.pixel_rays_base(np.array([[u, v]]))[0]
        return float(np.degrees(np.arctan2(ray[1], ray[0])))

    def max_undistorted_radius(self) -> float:
        """The normalised radius up to which the radial distortion r(1 + k1 r^2 + k2 r^4 + k3 r^6)
        still grows with r (inf without distortion): beyond it the model is not a camera."""
        k1, k2, k3 = self.dist[0], self.dist[1], self.dist[4]
        # d/dr of the distorted radius, as a polynomial in x = r^2: 1 + 3 k1 x + 5 k2 x^2 + 7 k3 x^3
        roots = np.roots([7 * k3, 5 * k2, 3 * k1, 1.0]) if (k1 or k2 or k3) else []
        xs = [r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0]
        return float(np.sqrt(min(xs))) if xs else float("inf")

    def _distort(self, x, y):
        k1, k2, p1, p2, k3 = self.dist
        if not np.any(self.dist):
            return x, y
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd

    def scaled(self, sx: float, sy: float | None = None) -> "Camera":
        """The same camera for an image resized by (sx, sy)."""
        sy = sx if sy is None else sy
        return Camera(round(self.width * sx), round(self.height * sy), resized_K(self.K, sx, sy), self.dist.copy(),
                      self.translation.copy(), self.rpy.copy())

    # --- camera.yaml --------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "image_width": int(self.width),
            "image_height": int(self.height),
            "camera_matrix": {"rows": 3, "cols": 3, "data": [float(x) for x in self.K.ravel()]},
            "distortion_model": "plumb_bob",
            "distortion_coefficients": {"rows": 1, "cols": 5, "data": [float(x) for x in self.dist]},
            "extrinsics": {"translation": [float(x) for x in self.translation],
                           "rpy": [float(x) for x in self.rpy]},
        }
