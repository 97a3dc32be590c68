"""Learning: QD repertoire search and collection, the episode dataset, baselines, generative models.

The layer that may run the pybullet emulator in-process (collection executes every kept throw).
"""
