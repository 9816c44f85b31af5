# arbiter/field: the DLAFF force field the arbiter acted on, for viewers and recorders.
std_msgs/Header header
string mode
float32 speed_actual
float32 turn_actual
# F_Q per quadrant in the order FL, FR, RL, RR
float32[4] force
LayerField[] layers
