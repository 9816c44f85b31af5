# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# DEVELOPMENT, the chair's half of the two-host split: the sim runs on a laptop
# (two-host-laptop.yaml) and reaches this router over the link between the two. The
# router authenticates every session and its access control (deploy/zenoh/secure/
# router-dev.json5, made from tools/identities.py) gives each identity one job: only
# `arbiter` may put arbiter/command and only `motor` motor/command, both over the chair's
# loopback only. Not for a chair someone sits in: there the sensors must be the chair's own
# (secure-chair.yaml). Provision first: `forcefield credentials --enable remote-driver`
# (the laptop's joystick); the placeholder passwords are refused. The router: `--listen
# tcp/<chair>:7447 --listen tcp/127.0.0.1:7447`. docs/safety.md, "Two hosts".
name: two-host-chair
monitor_zenoh: deploy/zenoh/secure/monitor.json5  # `up`'s own status session
services:
  - {name: router, args: ["--zenoh", "deploy/zenoh/secure/router-dev.json5"]}
  - {name: record, args: ["--zenoh", "deploy/zenoh/secure/record.json5", "--out", "{record}"], when: record, on_exit: respawn}
  - {name: perception, args: ["--zenoh", "deploy/zenoh/secure/perception.json5"]}
  - {name: arbiter, args: ["--zenoh", "deploy/zenoh/secure/arbiter.json5", "--set", "mode={assist}"]}
  - {name: motor, args: ["--zenoh", "deploy/zenoh/secure/motor.json5", "--set", "output=sim"]}
