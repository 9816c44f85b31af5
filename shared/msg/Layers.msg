# perception/layers: per layer, the nearest range in each of N polar bins over 360 deg.
# Bin i covers [angle_min + i*angle_increment, angle_min + (i+1)*angle_increment).
# header.stamp is the stamp of the oldest sensor input that went into it.
std_msgs/Header header
float32 angle_min
float32 angle_increment
LayerRanges[] layers
