# arbiter/command: the damped wheel demands (v'_ml, v'_mr, m/s) and why.
std_msgs/Header header
string mode
float32 speed
float32 turn
float32 demand_left
float32 demand_right
float32 left
float32 right
# F_Q per quadrant in the order FL, FR, RL, RR
float32[4] force
string reason
