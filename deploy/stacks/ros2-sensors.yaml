# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The real chair with ROS 2 sensor drivers: as `chair.yaml`, but the LIDAR and the depth
# camera come from ROS 2 (any driver that publishes sensor_msgs/LaserScan, Image and
# CameraInfo) through `forcefield ros2`, which takes the place of `forcefield sensors`
# (topic names: deploy/devices/ros2.yaml). The bridge also shows the stack on ROS 2 under
# /forcefield/<chair> for RViz2 or Foxglove (docs/ros2.md). Needs the ROS 2 extra
# (make setup-ros2). `make up PROFILE=ros2-sensors`; start the drivers with ros2 launch
# beside it, on the same ROS_DOMAIN_ID.
name: ros2-sensors
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record, on_exit: respawn}
  - {name: ros2, args: ["--config", "deploy/devices/ros2.yaml"]}
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: motor, args: ["--set", "output=serial:/dev/forcefield-bridge-motor"]}
  - {name: joystick, args: ["--set", "source=serial:/dev/forcefield-bridge-joystick"]}
  - {name: view, args: ["{view_flag}"], when: view_flag, on_exit: respawn}
