# dpp_msgs/msg/EpisodeMarker: the start or the end of one episode (/dpp/episode).
uint8 START=0
uint8 END=1
uint8 OUTCOME_NONE=0
uint8 OUTCOME_SUCCESS=1
uint8 OUTCOME_DROPPED=2
uint8 OUTCOME_OUT_OF_REACH=3
uint8 OUTCOME_TIMEOUT=4
std_msgs/Header header           # stamp: the time of the start or end
uint32 episode                   # episode number within the recording
uint8 kind                       # START or END
uint8 outcome                    # END only: one of the OUTCOME_ values
float64 time_to_rest_s           # END only: s from the throw to rest, NaN if it never came to rest
uint64 seed                      # START only: the throw's seed
geometry_msgs/Point position     # START only: initial ball position, m
geometry_msgs/Vector3 velocity   # START only: initial ball velocity, m/s
