# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The TLS variant of two-host-laptop.yaml: the same identities, each with a certificate from
# the chair's own CA (`forcefield credentials --tls --router-host <chair>`), subjects by
# common name; the router accepts TLS only, so every endpoint is tls/: `forcefield up
# --profile two-host-laptop-tls --endpoint tls/<chair>:7447`. docs/safety.md, Provisioning.
# DEVELOPMENT, the laptop's half of the two-host split: the sim world (the sensors and
# the chair's wheels) under the identity `sim`, the joystick under `remote-driver` (no
# credentials until `forcefield credentials --enable remote-driver`), the viewer under the
# read-only `viewer`, each a client of the chair's router (--connect tcp/<chair>:7447, or
# edit the files). None of them may put arbiter/command or motor/command, set parameters
# or declare another service's keys; the laptop carries no `monitor` credentials (`up`'s
# status session here is the viewer's). docs/safety.md, "Two hosts".
name: two-host-laptop-tls
monitor_zenoh: deploy/zenoh/secure-tls/viewer.json5  # `up`'s own status session: read-only
services:
  - {name: sim, args: ["--zenoh", "deploy/zenoh/secure-tls/sim.json5", "--set", "scenario={scenario}", "--set", "interactive={interactive}"]}
  - {name: joystick, args: ["--zenoh", "deploy/zenoh/secure-tls/remote-driver.json5", "--set", "source={driver}", "--set", "scenario={scenario}"]}
  - {name: view, args: ["--zenoh", "deploy/zenoh/secure-tls/viewer.json5", "{view_flag}"], when: view_flag, on_exit: respawn}
