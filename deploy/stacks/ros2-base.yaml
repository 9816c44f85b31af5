# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# A collision monitor for any ROS 2 base (docs/ros2.md): teleop or Nav2 publish
# geometry_msgs/Twist on /cmd_vel, `forcefield ros2` makes it the joystick (v, w within
# the chair profile's limits), the arbiter damps it with the ROS 2 sensors' layers, and
# the damped command leaves on /cmd_vel_safe for the base's controller. /odom gives the
# measured motion (motor/state). No joystick gateway (the bridge owns `joystick`), no
# motor driver (the base drives its own wheels), no sim. The base's footprint, track,
# limits, layers and sensor mounts are its chair profile (deploy/chairs/default.yaml
# unless the services get --chair; single values with `forcefield up --set
# <service>.chair.drive.max_speed=0.5`, for each of ros2, perception and arbiter). Stale input stops:
# cmd_vel silent for 150 ms gives a neutral joystick, and a command older than 150 ms
# gives a zero cmd_vel_safe. For TwistStamped: --set ros2.stamped=true.
name: ros2-base
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record, on_exit: respawn}
  - {name: ros2, args: ["--config", "deploy/devices/ros2.yaml", "--set", "odom=/odom",
                        "--set", "cmd_vel=/cmd_vel", "--set", "cmd_vel_safe=/cmd_vel_safe"]}
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: view, args: ["{view_flag}"], when: view_flag, on_exit: respawn}
