# The CartPole state, estimated (/cartpole/estimated_state) or true (/cartpole/true_state).
std_msgs/Header header      # stamp: capture time of the newest frame used; frame_id: "cartpole"
uint64 step                 # step index within the episode that this state is for
uint32 episode
float64 x                   # cart position [m]
float64 x_dot               # cart velocity [m/s]
float64 theta               # pole angle [rad], 0 = upright
float64 theta_dot           # pole angular velocity [rad/s]
float64[16] covariance      # row-major 4x4 of [x, x_dot, theta, theta_dot]; all zero where unknown
