# dpp_msgs/msg/BallState: one ball-state estimate in the world frame (SI units).
# Topics: the online observer's estimate (/dpp/observer/state) and, in simulator
# recordings, the simulator's truth (/dpp/truth/state).
std_msgs/Header header           # stamp: the time the state holds for; frame_id: the world frame
geometry_msgs/Point position     # m
geometry_msgs/Vector3 velocity   # m/s
float32[6] variance              # diagonal of the covariance: x, y, z (m^2), vx, vy, vz ((m/s)^2)
bool valid                       # the observer's track is converged (always true for truth)
bool contact                     # the ball rests (rolls) on the blade
