# dpp_msgs/msg/BlobDetection: the window manager's ball detection in one frame of one
# camera (/dpp/camera/<name>/blobs).
std_msgs/Header header           # stamp: the frame's time; frame_id: the camera's optical frame
float32 u_px                     # centroid column, px
float32 v_px                     # centroid row, px
float32 mass                     # blob zeroth moment, grey levels
bool found                       # a blob was found in the window
float32 window_u_px              # search-window centre column, px
float32 window_v_px              # search-window centre row, px
float32 window_half_px           # search-window half size, px
