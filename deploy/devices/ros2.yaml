# yaml-language-server: $schema=../../docs/schemas/ros2.schema.json
# ROS 2 sensor drivers in place of the sim's or `forcefield sensors`' devices, read by
# `forcefield ros2 --config deploy/devices/ros2.yaml` (deploy/stacks/ros2-*.yaml). Each key
# names the ROS 2 topic whose messages become that bus topic, unchanged (CDR bytes):
#   scan        sensor_msgs/LaserScan -> sensors/scan          (rplidar_ros, sllidar_ros2, urg_node2, ...)
#   depth       sensor_msgs/Image     -> sensors/depth         16UC1 mm or 32FC1 m, REP 118 optical frame
#   camera_info sensor_msgs/CameraInfo -> sensors/camera_info  the depth stream's intrinsics
# Below: what realsense2_camera 4.x (camera_namespace and camera_name both `camera`) and
# rplidar_ros publish by default; "" turns a sensor off. Where each sensor sits on the
# chair (the mount pose) is the chair profile's (deploy/chairs/*.yaml, sensors:), as for
# every sensor source: perception reads it there, not from TF. The drivers must stamp
# with the system clock (their default; not use_sim_time): perception and the arbiter
# judge staleness by the stamps, so a driver on another clock stops the chair.
scan: /scan
depth: /camera/camera/depth/image_rect_raw
camera_info: /camera/camera/depth/camera_info
# ROS_DOMAIN_ID (-1: the environment's) and discovery (localhost: this computer only,
# like the rest of the stack; subnet for drivers on another computer)
domain_id: -1
discovery: localhost
