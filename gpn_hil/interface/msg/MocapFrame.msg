# One reconstructed motion-capture frame (key tracking/frames).
std_msgs/Header header        # stamp: capture (mid-exposure) time on the source's clock; frame_id "world"
uint32 frame_number           # increases by one per camera frame (gaps: frames lost on the way)
uint32 throw_id               # the throw, when the source numbers them (the emulator); else 0
gpn_hil_msgs/LabeledMarker[] markers
