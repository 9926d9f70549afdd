# A push of the cart: commanded (/cartpole/action) or applied (/cartpole/applied_action).
uint8 PUSH_LEFT=0
uint8 PUSH_RIGHT=1
std_msgs/Header header      # stamp copied from the state it answers (end-to-end latency is measurable)
uint64 step
uint32 episode
uint8 action
