"""The contract between the daemons: zenoh key space, wire messages and codecs, sessions.

`robot_emulator` and `tracking` depend on this package (and on the shared robot description in
`gpn_hil.robot.baxter`), never on planner internals.
"""
