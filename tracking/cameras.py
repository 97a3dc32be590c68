"""Emulated motion-capture cameras: a rig of pinhole cameras with lens distortion (OpenCV model).

The default rig is what a lab would mount for throwing: 8 cameras on a 4.5 m ring around the
landing area, 2.8 m up, each aimed at a point on the floor near the middle of the area. The
intrinsics are those of a 1.3 MP OptiTrack-class camera (1280 × 1024 px, 56° horizontal field of
view) with mild barrel distortion. Projection is `cv2.projectPoints`; undistortion for
triangulation is `cv2.undistortPoints`, so both directions use the same lens model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class Camera:
    """One camera.

    Attributes:
        name: label.
        position: (3,) optical centre in the world frame, m.
        look_at: (3,) the world point on the optical axis.
        image_size: (width, height) px.
        focal_px: focal length in px (square pixels).
        distortion: OpenCV coefficients (k1, k2, p1, p2, k3).
    """

    name: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    image_size: tuple[int, int] = (1280, 1024)
    focal_px: float = 1204.0  # 640 px / tan(28°): 56° horizontal field of view
    distortion: tuple[float, float, float, float, float] = (-0.05, 0.01, 0.0, 0.0, 0.0)
    rotation: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        forward = np.subtract(self.look_at, self.position).astype(float)
        if np.linalg.norm(forward) < 1e-6:
            raise ValueError(f"camera {self.name}: look_at must differ from position")
        forward /= np.linalg.norm(forward)
        # Camera frame: z forward, x right, y down (OpenCV), with world z as "up".
        right = np.cross(forward, [0.0, 0.0, 1.0])
        if np.linalg.norm(right) < 1e-6:
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        object.__setattr__(self, "rotation", np.stack([right, down, forward]))  # world → camera

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) intrinsic matrix K."""
        w, h = self.image_size
        return np.array([[self.focal_px, 0, w / 2], [0, self.focal_px, h / 2], [0, 0, 1.0]])

    def depth(self, points: np.ndarray) -> np.ndarray:
        """(N,) distance of (N, 3) world points along the optical axis, m."""
        return (np.asarray(points) - self.position) @ self.rotation[2]

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixel coordinates of (N, 3) world points (in front of the camera)."""
        rvec, _ = cv2.Rodrigues(self.rotation)
        tvec = -self.rotation @ np.asarray(self.position, float)
        pixels, _ = cv2.projectPoints(
            np.asarray(points, float).reshape(-1, 1, 3),
            rvec,
            tvec,
            self.matrix,
            np.asarray(self.distortion, float),
        )
        return pixels.reshape(-1, 2)

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 3) unit world directions of the rays through (N, 2) distorted pixels."""
        normalised = cv2.undistortPoints(
            np.asarray(pixels, float).reshape(-1, 1, 2),
            self.matrix,
            np.asarray(self.distortion, float),
        ).reshape(-1, 2)
        # (x, y, 1) @ rotation written out: each row's ray is then the same whether it is
        # undistorted alone or with a batch (a matrix product rounds by the batch's shape), so
        # a throw's frames do not depend on how its ground truth was cut into batches.
        right, down, forward = self.rotation
        directions = normalised[:, :1] * right + normalised[:, 1:] * down + forward
        return directions / np.linalg.norm(directions, axis=1, keepdims=True)

    def in_image(self, pixels: np.ndarray, margin_px: float = 2.0) -> np.ndarray:
        """(N,) whether pixels fall inside the sensor, `margin_px` from its edge."""
        w, h = self.image_size
        return (
            (pixels[:, 0] >= margin_px)
            & (pixels[:, 0] <= w - margin_px)
            & (pixels[:, 1] >= margin_px)
            & (pixels[:, 1] <= h - margin_px)
        )


def ring_rig(
    count: int = 8,
    radius: float = 4.5,
    height: float = 2.8,
    center: tuple[float, float] = (0.6, -0.6),
    aim_height: float = 0.3,
) -> tuple[Camera, ...]:
    """`count` cameras evenly on a ring of `radius` around `center`, aimed at its middle.

    The default centre is the middle of the shipped repertoire's landing area (robot at the
    origin facing +x, throwing with its right arm).
    """
    if count < 2:
        raise ValueError("a rig needs at least 2 cameras to triangulate")
    cameras = []
    for i in range(count):
        angle = 2 * np.pi * (i + 0.5) / count
        position = (center[0] + radius * np.cos(angle), center[1] + radius * np.sin(angle), height)
        cameras.append(Camera(f"cam{i + 1}", position, (center[0], center[1], aim_height)))
    return tuple(cameras)
