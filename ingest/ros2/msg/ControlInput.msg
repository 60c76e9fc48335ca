# dpp_msgs/msg/ControlInput: the input of one control step of the live controller
# (/dpp/controller/input): the estimate it acted on.
std_msgs/Header header                    # stamp: the control step's time
builtin_interfaces/Time estimate_stamp    # time of the newest measurement in the estimate
geometry_msgs/Point position              # estimate for the step time, m
geometry_msgs/Vector3 velocity            # m/s
bool valid                                # the observer's validity flag
