# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The laptop's half of the two-host stack: the sim world (sensors and the chair's wheels),
# the joystick and the viewer, each a client of the chair's router under the one identity
# `laptop` (deploy/zenoh/secure/laptop.json5), which may put the joystick, the sensors and
# the sim's topics, never arbiter/command or motor/command. There is no router here: every
# session goes to the chair's (`--connect tcp/<chair>:7447`, or edit laptop.json5). Start
# the entries in order, each as `forcefield <name> <args>`; see docs/safety.md, "Two hosts",
# for what `forcefield up` still needs to run this profile.
name: two-host-laptop
monitor_zenoh: deploy/zenoh/secure/monitor.json5  # `up`'s own status session
services:
  - {name: sim, args: ["--zenoh", "deploy/zenoh/secure/laptop.json5", "--set", "scenario={scenario}", "--set", "interactive={interactive}"]}
  - {name: joystick, args: ["--zenoh", "deploy/zenoh/secure/laptop.json5", "--set", "source={driver}", "--set", "scenario={scenario}"]}
  - {name: view, args: ["--zenoh", "deploy/zenoh/secure/laptop.json5", "{view_flag}"], when: view_flag, on_exit: respawn}
