"""Ball tracking: emulated OptiTrack cameras, NatNet streaming and landing estimation.

- `tracking.cameras`, `tracking.mocap`, `tracking.triangulation`: the emulated rig.
- `tracking.landing`, `tracking.tracker`: landing events from frames, whatever their source.
- `tracking.natnet`: NatNet 4.1 server and client.
- `tracking.wire`: to and from the zenoh messages; `tracking.daemon`: `gpn-hil-tracker`.
"""
