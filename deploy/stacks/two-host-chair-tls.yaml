# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The TLS variant of two-host-chair.yaml: the same identities, each with a certificate from
# the chair's own CA (`forcefield credentials --tls --router-host <chair>`), subjects by
# common name; the router accepts TLS only, so every endpoint is tls/: `forcefield up
# --profile two-host-chair-tls --endpoint tls/<chair>:7447`. docs/safety.md, Provisioning.
# DEVELOPMENT, the chair's half of the two-host split: the sim runs on a laptop
# (two-host-laptop.yaml) and reaches this router over the link between the two. The
# router authenticates every session and its access control (deploy/zenoh/secure-tls/
# router-dev.json5, made from tools/identities.py) gives each identity one job: only
# `arbiter` may put arbiter/command and only `motor` motor/command, both over the chair's
# loopback only. Not for a chair someone sits in: there the sensors must be the chair's own
# (secure-chair.yaml). Provision first: `forcefield credentials --enable remote-driver`
# (the laptop's joystick); the placeholder passwords are refused. The router: `--listen
# tcp/<chair>:7447 --listen tcp/127.0.0.1:7447`. docs/safety.md, "Two hosts".
name: two-host-chair-tls
monitor_zenoh: deploy/zenoh/secure-tls/monitor.json5  # `up`'s own status session
services:
  - {name: router, args: ["--zenoh", "deploy/zenoh/secure-tls/router-dev.json5"]}
  - {name: record, args: ["--zenoh", "deploy/zenoh/secure-tls/record.json5", "--out", "{record}"], when: record, on_exit: respawn}
  - {name: perception, args: ["--zenoh", "deploy/zenoh/secure-tls/perception.json5"]}
  - {name: arbiter, args: ["--zenoh", "deploy/zenoh/secure-tls/arbiter.json5", "--set", "mode={assist}"]}
  - {name: motor, args: ["--zenoh", "deploy/zenoh/secure-tls/motor.json5", "--set", "output=sim"]}
