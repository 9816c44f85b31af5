# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The chair's half of the two-host stack: the router every session authenticates to, with
# access control (deploy/zenoh/secure/router.json5), and the services that decide what the
# wheels do. The laptop runs two-host-laptop.yaml and reaches this router over the link
# between the two (its address: --listen tcp/<chair>:7447 here, laptop.json5 there). Each service has its own identity: only `arbiter` may put arbiter/command and
# only `motor` motor/command. Replace the placeholder passwords before use (docs/safety.md).
# Start the entries in order, each as `forcefield <name> <args>` (the router with --listen
# tcp/<chair>:7447 --listen tcp/127.0.0.1:7447); `forcefield up` runs them once its own
# status session can authenticate as `monitor` (docs/safety.md, "Two hosts").
name: two-host-chair
monitor_zenoh: deploy/zenoh/secure/monitor.json5  # `up`'s own status session
services:
  - {name: router, args: ["--zenoh", "deploy/zenoh/secure/router.json5"]}
  - {name: record, args: ["--zenoh", "deploy/zenoh/secure/record.json5", "--out", "{record}"], when: record, on_exit: respawn}
  - {name: perception, args: ["--zenoh", "deploy/zenoh/secure/perception.json5"]}
  - {name: arbiter, args: ["--zenoh", "deploy/zenoh/secure/arbiter.json5", "--set", "mode={assist}"]}
  - {name: motor, args: ["--zenoh", "deploy/zenoh/secure/motor.json5", "--set", "output=sim"]}
