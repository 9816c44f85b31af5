# sim/events: collision, drop, goal, timeout or stuck.
std_msgs/Header header
string kind
string layer
string obstacle
# front, side or rear
string where
bool in_view
float64 x
float64 y
float64 t
