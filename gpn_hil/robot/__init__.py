"""The robot model: Baxter's URDF, joints and limits, start pose, kinematics, collision geometry.

The lowest layer: it imports nothing else of the project but `gpn_hil.files`.
"""
