# dpp_msgs/msg/TruthImpact: one impact of the simulator's truth (/dpp/truth/impacts).
uint8 IMPACT=0
uint8 CONTACT_BEGINS=1
uint8 CONTACT_ENDS=2
std_msgs/Header header           # stamp: the impact time
float64 impulse_mps              # impulse per mass, m/s
geometry_msgs/Point position     # ball position, m
float64 vn_rel_mps               # normal speed relative to the paddle, m/s
uint8 kind                       # IMPACT, CONTACT_BEGINS or CONTACT_ENDS
