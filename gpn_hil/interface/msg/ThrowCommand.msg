# A whole throw for the arm driver: the trajectory and when to open the gripper (key robot/right_arm/throw).
std_msgs/Header header                    # stamp: when the planner sent it (staleness is checked against it)
uint32 throw_id                           # chosen by the planner; echoed in status, ground truth and landing events
trajectory_msgs/JointTrajectory trajectory  # right-arm joints, time_from_start from 0, positions and velocities per point
float64 release_time                      # s after the trajectory's start at which the gripper opens
