"""The pybullet Baxter emulator: the robot, the floor, the ball and obstacles, headless.

`BaxterEmulator` executes joint trajectories and reports the ball's flight and every contact.
"""

from robot_emulator.world import BaxterEmulator, Contact, EmulatorConfig, ThrowResult

__all__ = ["BaxterEmulator", "Contact", "EmulatorConfig", "ThrowResult"]
