# motor/command: wheel demands sent to the drive (m/s), after the ramp limits.
std_msgs/Header header
float32 left
float32 right
# drive, watchdog or stopped
string state
