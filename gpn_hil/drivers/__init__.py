"""Arm-driver backends behind one `gpn_hil.interface.arm.ArmDriver` contract, picked by name.

- `emulator`: the pybullet Baxter emulator (`robot_emulator.driver`).
- `baxter`: a real Baxter through zenoh-bridge-ros1 (`gpn_hil.drivers.baxter`).
- `ros2_control`: any ROS 2 arm with a joint_trajectory_controller, through
  zenoh-bridge-ros2dds (`gpn_hil.drivers.ros2_control`).

Backends are imported only when picked, so a real-arm host never imports pybullet.
"""

BACKENDS = ("emulator", "baxter", "ros2_control")
