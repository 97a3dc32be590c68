# One labelled marker of a mocap frame (NatNet's sMarker).
int32 id                      # NatNet id: model id << 16 | marker id (the ball is 1)
string label                  # "ball"
geometry_msgs/Point position  # world frame, m
float32 residual              # mean distance of the camera rays from the marker, m
uint16 flags                  # NatNet marker flags: 1 occluded, 2 point-cloud solved, 4 model solved
uint8 rays                    # camera rays that reconstructed it (0: the source does not say)
