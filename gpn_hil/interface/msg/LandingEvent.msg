# Where the ball landed, or why that is not known (key tracking/landing).
std_msgs/Header header        # stamp: when it landed or was blocked (zero if unknown)
uint32 throw_id
string outcome                # "landed" | "blocked" | "not_observed"
bool final                    # false: an in-flight forecast, more will follow
bool has_point                # false: no estimate at all (point is zero)
geometry_msgs/Point point     # x, y of the landing (or blocking) point, m; z: height where the flight ended
float64 uncertainty           # 1-sigma horizontal uncertainty of point, m (inf if unknown)
uint32 observations           # flight positions the estimate rests on
