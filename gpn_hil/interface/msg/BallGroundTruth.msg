# The emulator's true ball and arm state, a batch of samples (key emulator/ground_truth).
# Only an emulator publishes this; the emulated cameras of the tracker film it.
std_msgs/Header header        # stamp: time of the first sample; frame_id "world"
uint32 throw_id               # increases with every executed throw
float64[] times               # s, emulator clock: increasing, also from one throw to the next
float64[] ball_positions      # 3 per sample: ball centre x, y, z in the world frame, m
float64[] arm_positions       # 7 per sample: right_s0 right_s1 right_e0 right_e1 right_w0 right_w1 right_w2, rad
uint8[] phases                # per sample: 0 held, 1 flying, 2 at rest after the flight
