"""Hardware in the loop: the planner daemon, the operator client, the local stack, MCAP recording.

Everything here talks to the others only over the contract (`gpn_hil.interface`).
"""
