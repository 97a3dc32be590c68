"""Motion: joint trajectories, ruckig retiming under Baxter's limits, obstacles, python-fcl checks.

Built on `gpn_hil.robot` and `gpn_hil.throw`.
"""
