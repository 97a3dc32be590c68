"""Do the default acceleration limits fit Baxter's effort limits? Inverse dynamics in pybullet.

For the start (neutral) pose and for random poses inside the joint limits, computes the joint
torques τ = M(q)·q̈ + C(q, q̇)q̇ + g(q) with every joint at its velocity limit and accelerating at
its acceleration limit (16 sign patterns), subtracts the gravity torque g(q) (Baxter's s1 spring
and gravity feed-forward carry that, see robot_emulator.world), and prints the peak of what is
left as a share of the URDF effort limit, per joint. Shares ≤ 1 mean the limits are reachable.

    python benchmarks/limits_torque_check.py [--poses 2000]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import pybullet as pb

from gpn_hil.robot.baxter import BaxterModel, resolved_urdf_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=2000)
    args = parser.parse_args()
    model = BaxterModel()
    limits = model.limits
    client = pb.connect(pb.DIRECT)
    robot = pb.loadURDF(
        str(resolved_urdf_path()),
        useFixedBase=True,
        flags=pb.URDF_USE_INERTIA_FROM_FILE,
        physicsClientId=client,
    )
    pb.setGravity(0, 0, -model.config.gravity, physicsClientId=client)
    infos = [
        pb.getJointInfo(robot, i, physicsClientId=client)
        for i in range(pb.getNumJoints(robot, physicsClientId=client))
    ]
    movable = [info[1].decode() for info in infos if info[2] != pb.JOINT_FIXED]
    arm = [movable.index(name) for name in model.joint_names]

    def arm_torques(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        full = [np.zeros(len(movable)) for _ in range(3)]
        for array, values in zip(full, (q, qd, qdd), strict=True):
            array[arm] = values
        tau = pb.calculateInverseDynamics(
            robot, *(a.tolist() for a in full), physicsClientId=client
        )
        return np.array(tau)[arm]

    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=7)))[::8]
    rng = np.random.default_rng(0)
    groups = (
        ("start pose", model.start_pose[None]),
        (f"{args.poses} random poses", rng.uniform(limits.lower, limits.upper, (args.poses, 7))),
    )
    for label, poses in groups:
        peak = np.zeros(7)
        for q in poses:
            gravity = arm_torques(q, np.zeros(7), np.zeros(7))
            for sign in signs:
                tau = arm_torques(q, sign * limits.velocity, sign * limits.acceleration)
                peak = np.maximum(peak, np.abs(tau - gravity))
        shares = " ".join(
            f"{n.removeprefix('right_')}={s:.2f}"
            for n, s in zip(model.joint_names, peak / limits.effort, strict=True)
        )
        print(f"{label}: peak |τ − g(q)| / effort limit: {shares}")
    pb.disconnect(client)


if __name__ == "__main__":
    main()
