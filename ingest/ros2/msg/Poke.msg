# dpp_msgs/msg/Poke: one disturbance of the ball in a simulator run (/dpp/truth/pokes).
std_msgs/Header header           # stamp: the poke's time
geometry_msgs/Vector3 dv_mps     # velocity change, m/s
