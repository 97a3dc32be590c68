"""An emulated OptiTrack system: cameras film the ground truth, Motive-style reconstruction.

For each frame (at `rate_hz`, mid-exposure timestamps) and each camera:

1. the ball is projected with OpenCV at several instants across the exposure; the blob centroid
   is their mean, so a fast ball's streak (motion blur) shifts and spreads it;
2. the centroid gets Gaussian pixel noise, larger for a longer streak (the same light spread over
   more pixels): σ = pixel_noise_px · √(1 + (streak / blob diameter)²);
3. the camera does not see the ball if it is behind the camera, outside the sensor, smaller than
   `min_blob_px`, or if the line of sight is blocked by the robot (in its pose at that instant)
   or an obstacle (pybullet ray tests against the same URDF and boxes as the emulator).

Cameras that see the ball give rays; ≥ 2 rays within the residual gate reconstruct it
(`tracking.triangulation`). Delivery: capture + half the exposure + latency + an exponential
jitter; with probability `bunching` a frame is held back and delivered with the next one, and
with probability `dropout` it is lost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.robot.baxter import BaxterModel, resolved_urdf_path
from gpn_hil.robot.config import RIGHT_ARM_JOINTS
from tracking.cameras import Camera, ring_rig
from tracking.frames import BALL_LABEL, BALL_MARKER_ID, FLAG_POINT_CLOUD_SOLVED, Marker, MocapFrame
from tracking.ground_truth import GroundTruth
from tracking.triangulation import triangulate

_EXPOSURE_SAMPLES = 5
_NOISE, _DELIVERY = 0, 1  # random streams of a frame


@dataclass(frozen=True)
class MocapSettings:
    """How the emulated mocap system behaves (defaults: a Prime-class system at 120 Hz).

    Attributes:
        rate_hz: frame rate (OptiTrack runs 120, 240 or 360 Hz for this).
        exposure_s: shutter time.
        pixel_noise_px: 1-σ centroid noise of a sharp blob, px.
        min_blob_px: a blob smaller than this many pixels across is not detected.
        residual_gate_m: rays farther than this from the reconstruction are rejected.
        min_rays: cameras needed to reconstruct the ball.
        latency_s: fixed delay from the end of exposure to delivery (processing, network).
        jitter_s: mean of an exponential extra delivery delay.
        bunching: probability that a frame is delivered together with the next.
        dropout: probability that a frame is lost entirely.
        seed: seeds every random draw.
    """

    rate_hz: float = 120.0
    exposure_s: float = 0.0005
    pixel_noise_px: float = 0.1
    min_blob_px: float = 4.0
    residual_gate_m: float = 0.01
    min_rays: int = 2
    latency_s: float = 0.004
    jitter_s: float = 0.0005
    bunching: float = 0.02
    dropout: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        checks = {
            "rate_hz": 0 < self.rate_hz <= 1000,
            "exposure_s": 0 < self.exposure_s * max(self.rate_hz, 1e-9) < 1,
            "pixel_noise_px": self.pixel_noise_px >= 0,
            "min_blob_px": self.min_blob_px >= 0,
            "residual_gate_m": self.residual_gate_m > 0,
            "min_rays": self.min_rays >= 2,
            "latency_s": self.latency_s >= 0,
            "jitter_s": self.jitter_s >= 0,
            "bunching": 0 <= self.bunching < 1,
            "dropout": 0 <= self.dropout < 1,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(
                f"invalid mocap settings: {', '.join(f'{b}={getattr(self, b)}' for b in bad)}"
            )


class OcclusionScene:
    """The robot and obstacles in a pybullet world of their own, for line-of-sight tests.

    Args:
        model: the Baxter model (same URDF, frozen joints and base as the emulator).
        obstacles: box obstacles in the scene.
    """

    def __init__(self, model: BaxterModel, obstacles: tuple[BoxObstacle, ...] = ()) -> None:
        self._client = pb.connect(pb.DIRECT)
        self.robot = pb.loadURDF(
            str(resolved_urdf_path(model.frozen_joints())),
            basePosition=[0, 0, model.base_height],
            useFixedBase=True,
            flags=pb.URDF_USE_IMPLICIT_CYLINDER,
            physicsClientId=self._client,
        )
        names = {
            pb.getJointInfo(self.robot, i, physicsClientId=self._client)[1].decode(): i
            for i in range(pb.getNumJoints(self.robot, physicsClientId=self._client))
        }
        self._arm = [names[n] for n in RIGHT_ARM_JOINTS]
        self._obstacles: list[int] = []
        self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles: tuple[BoxObstacle, ...]) -> None:
        """Replace the scene's boxes."""
        for body in self._obstacles:
            pb.removeBody(body, physicsClientId=self._client)
        self._obstacles = []
        for box in obstacles:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=list(box.half_extents), physicsClientId=self._client
            )
            self._obstacles.append(
                pb.createMultiBody(
                    0,
                    shape,
                    basePosition=list(box.center),
                    baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, box.yaw]),
                    physicsClientId=self._client,
                )
            )

    def clear_lines(self, arm: np.ndarray, origins: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(K,) whether each segment origin → target misses the robot (at joint angles `arm`)
        and every obstacle."""
        for joint, q in zip(self._arm, arm, strict=True):
            pb.resetJointState(self.robot, joint, float(q), physicsClientId=self._client)
        hits = pb.rayTestBatch(origins.tolist(), targets.tolist(), physicsClientId=self._client)
        return np.array([hit[0] < 0 for hit in hits], dtype=bool)

    def close(self) -> None:
        if self._client is not None and pb.isConnected(self._client):
            pb.disconnect(self._client)
        self._client = None


class EmulatedMocap:
    """Films ground truth with a camera rig and reconstructs the ball, frame by frame.

    Args:
        model: the Baxter model (occluding robot, ball radius).
        settings: `MocapSettings`.
        cameras: the rig (default `ring_rig()`).
        obstacles: boxes in the scene (they occlude).
    """

    def __init__(
        self,
        model: BaxterModel,
        settings: MocapSettings | None = None,
        cameras: tuple[Camera, ...] | None = None,
        obstacles: tuple[BoxObstacle, ...] = (),
    ) -> None:
        self.settings = settings or MocapSettings()
        self.cameras = cameras or ring_rig()
        self.radius = model.config.ball.radius
        self.scene = OcclusionScene(model, obstacles)
        self._origins = np.array([c.position for c in self.cameras], float)
        self._next_frame = 0

    def set_obstacles(self, obstacles: tuple[BoxObstacle, ...]) -> None:
        self.scene.set_obstacles(obstacles)

    def frame_times(self, truth: GroundTruth, after: float = -np.inf) -> np.ndarray:
        """Mid-exposure times of the frames within the ground truth's span, later than `after`.

        Frames fall on multiples of the frame period on the ground truth's clock, so capturing a
        growing ground truth piece by piece (`after` = the last frame's time) gives the same
        frames as capturing it whole.
        """
        period = 1.0 / self.settings.rate_hz
        first = np.ceil((truth.times[0] + self.settings.exposure_s / 2) / period)
        last = np.floor((truth.times[-1] - self.settings.exposure_s / 2) / period)
        times = np.arange(first, last + 1) * period
        return times[times > after + 1e-9]

    def observe(self, truth: GroundTruth, times: np.ndarray) -> list[list[tuple[int, np.ndarray]]]:
        """Per frame, the (camera index, unit world direction (3,) of the ray through the ball's
        centroid in its image) of every camera that sees the ball."""
        if len(times) == 0:
            return []
        s = self.settings
        offsets = np.linspace(-s.exposure_s / 2, s.exposure_s / 2, _EXPOSURE_SAMPLES)
        sub_ball, _ = truth.at((times[:, None] + offsets[None]).ravel())
        sub_ball = sub_ball.reshape(len(times), _EXPOSURE_SAMPLES, 3)
        middle, arm = truth.at(times)
        noise = np.stack(
            [self._frame_rng(t, _NOISE).normal(size=(len(self.cameras), 2)) for t in times]
        )
        seen: list[list[tuple[int, np.ndarray]]] = [[] for _ in times]
        candidates = np.zeros((len(times), len(self.cameras)), dtype=bool)
        rays = np.zeros((len(times), len(self.cameras), 3))
        for j, camera in enumerate(self.cameras):
            depth = camera.depth(middle)
            pixels = camera.project(sub_ball.reshape(-1, 3)).reshape(
                len(times), _EXPOSURE_SAMPLES, 2
            )
            centroid = pixels.mean(axis=1)
            streak = np.linalg.norm(pixels[:, -1] - pixels[:, 0], axis=1)
            blob = 2 * camera.focal_px * self.radius / np.maximum(depth, 1e-6)
            sigma = s.pixel_noise_px * np.sqrt(1 + (streak / np.maximum(blob, 1e-6)) ** 2)
            centroid = centroid + noise[:, j] * sigma[:, None]
            candidates[:, j] = (depth > 0.1) & (blob >= s.min_blob_px) & camera.in_image(centroid)
            # Every frame's ray in one undistortion: one call per sighting was a tenth of the
            # tracker's time (py-spy, fast-emulated throws).
            rays[:, j] = camera.rays(centroid)
        for k in range(len(times)):
            cams = np.flatnonzero(candidates[k])
            if len(cams) == 0:
                continue
            # Stop the sight line just short of the ball's surface, so the ball does not block
            # itself; what remains between camera and ball is robot or obstacle.
            toward = self._origins[cams] - middle[k]
            toward /= np.linalg.norm(toward, axis=1, keepdims=True)
            clear = self.scene.clear_lines(
                arm[k], self._origins[cams], middle[k] + 1.05 * self.radius * toward
            )
            seen[k] = [(int(j), rays[k, j]) for j in cams[clear]]
        return seen

    def capture(self, truth: GroundTruth, after: float = -np.inf) -> list[MocapFrame]:
        """The frames a mocap system would deliver while `truth` happens (those later than
        `after`), in delivery order."""
        s = self.settings
        times = self.frame_times(truth, after)
        frames = []
        for time, sightings in zip(times, self.observe(truth, times), strict=True):
            frame_number = self._next_frame
            self._next_frame += 1
            markers: tuple[Marker, ...] = ()
            if len(sightings) >= s.min_rays:
                origins = self._origins[[j for j, _ in sightings]]
                directions = np.array([ray for _, ray in sightings])
                marker = triangulate(origins, directions, s.residual_gate_m, s.min_rays)
                if marker is not None:
                    markers = (
                        Marker(
                            BALL_MARKER_ID,
                            BALL_LABEL,
                            marker.position,
                            marker.residual,
                            FLAG_POINT_CLOUD_SOLVED,
                            marker.rays,
                        ),
                    )
            rng = self._frame_rng(time, _DELIVERY)
            delay = s.exposure_s / 2 + s.latency_s + rng.exponential(s.jitter_s)
            frame = MocapFrame(
                frame_number, float(time), markers, float(time + delay), truth.throw_id
            )
            frames.append((frame, rng.random() < s.dropout, rng.random() < s.bunching))
        return _deliver(frames)

    def _frame_rng(self, time: float, purpose: int) -> np.random.Generator:
        # One generator per frame (its index on the frame grid) and purpose: a frame's noise
        # does not depend on how the ground truth was cut into pieces or what came before.
        index = round(time * self.settings.rate_hz)
        return np.random.default_rng([self.settings.seed, purpose, index])

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> EmulatedMocap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _deliver(frames: list[tuple[MocapFrame, bool, bool]]) -> list[MocapFrame]:
    """Frames in delivery order from (frame, lost, held back): a frame held back goes out with
    the next one; a lost one never arrives. Delivery stays in order (one UDP path), so a late
    frame delays those behind it."""
    delivered: list[MocapFrame] = []
    waiting: list[MocapFrame] = []
    last = -np.inf
    for frame, lost, held in frames:
        if lost:
            continue
        if held:
            waiting.append(frame)
            continue
        at = max(frame.delivery_time, last)
        delivered.extend(_delivered_at(f, at) for f in (*waiting, frame))
        waiting = []
        last = at
    delivered.extend(_delivered_at(f, max(f.delivery_time, last)) for f in waiting)
    return delivered


def _delivered_at(frame: MocapFrame, time: float) -> MocapFrame:
    return MocapFrame(frame.frame_number, frame.capture_time, frame.markers, time, frame.throw_id)
