# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The real chair: its sensors and the chair controller's serial bridge instead of the sim
# (`make up PROFILE=chair`). Everything between them is the same processes and code as
# PROFILE=sim. Device paths: deploy/devices/chair.yaml for the sensors, the bridge below;
# both are the stable names of the udev rules in docs/hardware.md. The bridge has one
# port per direction (docs/hardware.md, "One bridge, two ports"), one owner each.
# Loopback only, like every default profile: a laptop joins through the two-host profile,
# with authentication and access control (deploy/stacks/two-host-*.yaml, docs/safety.md).
name: chair
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record, on_exit: respawn}
  - {name: sensors, args: ["--config", "deploy/devices/chair.yaml"]}
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: motor, args: ["--set", "output=serial:/dev/forcefield-bridge-motor"]}
  - {name: joystick, args: ["--set", "source=serial:/dev/forcefield-bridge-joystick"]}
  - {name: view, args: ["{view_flag}"], when: view_flag, on_exit: respawn}
