# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# DEVELOPMENT, the laptop's half of the two-host split: the sim world (the sensors and
# the chair's wheels) under the identity `sim`, the joystick under `remote-driver` (no
# credentials until `forcefield credentials --enable remote-driver`), the viewer under the
# read-only `viewer`, each a client of the chair's router (--connect tcp/<chair>:7447, or
# edit the files). None of them may put arbiter/command or motor/command, set parameters
# or declare another service's keys; the laptop carries no `monitor` credentials (`up`'s
# status session here is the viewer's). docs/safety.md, "Two hosts".
name: two-host-laptop
monitor_zenoh: deploy/zenoh/secure/viewer.json5  # `up`'s own status session: read-only
services:
  - {name: sim, args: ["--zenoh", "deploy/zenoh/secure/sim.json5", "--set", "scenario={scenario}", "--set", "interactive={interactive}"]}
  - {name: joystick, args: ["--zenoh", "deploy/zenoh/secure/remote-driver.json5", "--set", "source={driver}", "--set", "scenario={scenario}"]}
  - {name: view, args: ["--zenoh", "deploy/zenoh/secure/viewer.json5", "{view_flag}"], when: view_flag, on_exit: respawn}
