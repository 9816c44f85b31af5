# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The real chair with a single-port bridge module (most USB-serial modules): as
# `chair.yaml`, plus `forcefield bridge`, which owns the module's port and serves it to
# the joystick gateway and the motor driver as two links (docs/hardware.md, "One bridge,
# one port"). `make up PROFILE=chair-one-port`; the links live in /run/forcefield (the
# systemd units' RuntimeDirectory; run as a user who may create it).
name: chair-one-port
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record, on_exit: respawn}
  - {name: bridge, args: ["--set", "port=/dev/forcefield-bridge"]}
  - {name: sensors, args: ["--config", "deploy/devices/chair.yaml"]}
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: motor, args: ["--set", "output=serial:/run/forcefield/bridge-motor"]}
  - {name: joystick, args: ["--set", "source=serial:/run/forcefield/bridge-joystick"]}
  - {name: view, args: ["{view_flag}"], when: view_flag, on_exit: respawn}
