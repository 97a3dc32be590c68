"""gpn-hil: Generative Policy Networks for diverse Baxter throwing, hardware in the loop.

The planner side and the learning: the Baxter model, the 15-D throw policy and its Eq. 3 plan,
the batched forward model, and (as they land) retiming, collision checking, QD collection, the
GPN and the planner daemon.
"""

__version__ = "0.1.0"
