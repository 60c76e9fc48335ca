# dpp_msgs/msg/Impact: one impact heard by the microphone (/dpp/mic/impacts).
std_msgs/Header header           # stamp: the detection time
float64 amplitude                # peak amplitude, full scale 1
