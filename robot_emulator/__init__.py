"""The pybullet Baxter emulator: the robot, the floor, the ball and obstacles, headless.

`BaxterEmulator` executes joint trajectories and reports the ball's flight and every contact;
`ArmRun` steps the same world one physics step at a time from its caller's commands.
"""

from robot_emulator.world import ArmRun, BaxterEmulator, Contact, EmulatorConfig, ThrowResult

__all__ = ["ArmRun", "BaxterEmulator", "Contact", "EmulatorConfig", "ThrowResult"]
