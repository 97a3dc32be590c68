# What the arm driver is doing (key robot/status, 10 Hz and on every change).
std_msgs/Header header
string backend            # "emulator", "baxter", "ros2_control", ...
string state              # "idle" | "executing" | "fault" | "estop"
string reason             # why it is in fault or e-stop, or why the last command was refused ("" if none)
uint32 throw_id           # the throw executing, or the last one
uint32 rejected           # commands refused since start (validation, state)
