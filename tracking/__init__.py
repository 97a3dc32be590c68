"""Ball tracking: emulated OptiTrack cameras, NatNet streaming and landing estimation.

Not built yet (issue 6). Until then the emulator's `ThrowResult` reports the ground-truth landing
point directly.
"""
