# dpp_msgs/msg/ControllerMode: the live controller's mode at one control step, the
# features it was chosen from and the thresholds in force (/dpp/controller/mode).
uint8 JUGGLE=0
uint8 CATCH=1
uint8 PALM=2
uint8 HOLD=3                     # no valid estimate: safe hold
std_msgs/Header header           # stamp: the control step's time
uint8 mode                       # JUGGLE, CATCH, PALM or HOLD
float64 eta_jpkg                 # eta: ball energy relative to the goal, J/kg
float64 phi_m                    # phi: horizontal distance from the goal, m
float64 kappa_mps                # kappa: horizontal speed, m/s
bool switched                    # the mode changed at this step
string thresholds_version        # the thresholds file's version (or its sha256)
float64 k1_jpkg                  # K1, J/kg
float64 k2_m                     # K2, m
float64 k3_mps                   # K3, m/s
float64 k4_jpkg                  # K4, J/kg
