"""The throw model: the 15-D policy and its Eq. 3 plan, ballistics, the batched forward model.

Built on `gpn_hil.robot`; knows nothing of timing laws, obstacles, learning or the bus.
"""
