# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# A REAL CHAIR with a laptop allowed to watch (chair.yaml's services, each under its own
# identity, through the chair's authenticating router deploy/zenoh/secure/router-chair.json5).
# Sensor data only from `sensors`, the joystick only from the chair's own gateway, both over
# the chair's loopback only: stolen credentials are useless from another host. There is no
# `sim` identity. A laptop may join as `viewer` (secure-laptop.yaml) or, for set-up,
# `monitor`; driving from off the chair needs `forcefield credentials --enable
# remote-driver`. Provision first (`forcefield credentials`). TLS instead of user/password:
# the same files under deploy/zenoh/secure-tls/ (`forcefield credentials --tls`).
name: secure-chair
monitor_zenoh: deploy/zenoh/secure/monitor.json5  # `up`'s own status session
services:
  - {name: router, args: ["--zenoh", "deploy/zenoh/secure/router-chair.json5"]}
  - {name: record, args: ["--zenoh", "deploy/zenoh/secure/record.json5", "--out", "{record}"], when: record, on_exit: respawn}
  - {name: sensors, args: ["--zenoh", "deploy/zenoh/secure/sensors.json5", "--config", "deploy/devices/chair.yaml"]}
  - {name: perception, args: ["--zenoh", "deploy/zenoh/secure/perception.json5"]}
  - {name: arbiter, args: ["--zenoh", "deploy/zenoh/secure/arbiter.json5", "--set", "mode={assist}"]}
  - {name: motor, args: ["--zenoh", "deploy/zenoh/secure/motor.json5", "--set", "output=serial:/dev/forcefield-bridge-motor"]}
  - {name: joystick, args: ["--zenoh", "deploy/zenoh/secure/joystick.json5", "--set", "source=serial:/dev/forcefield-bridge-joystick"]}
