# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The sim world driven from ROS 2: teleop_twist_keyboard (or Nav2) publishes /cmd_vel,
# `forcefield ros2` makes it the joystick, the arbiter damps it and the motor driver
# drives the simulated chair; the damped command goes back out on /cmd_vel_safe and the
# whole stack is on ROS 2 under /forcefield/<chair> (docs/ros2.md). The bridge owns
# `joystick`: no joystick gateway here. `forcefield up --profile ros2-sim --scenario S`.
name: ros2-sim
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record, on_exit: respawn}
  - {name: sim, args: ["--set", "scenario={scenario}", "--set", "interactive=true"]}  # a person drives (teleop)
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: motor, args: ["--set", "output=sim"]}
  - {name: ros2, args: ["--set", "cmd_vel=/cmd_vel", "--set", "cmd_vel_safe=/cmd_vel_safe"]}
  - {name: view, args: ["{view_flag}"], when: view_flag, on_exit: respawn}
