# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# A laptop watching a real chair (secure-chair.yaml): the viewer, read-only, as `viewer`
# (--connect tcp/<chair>:7447). `up`'s status session is the viewer's too. Nothing here can
# drive, set parameters or put sensor data.
name: secure-laptop
monitor_zenoh: deploy/zenoh/secure/viewer.json5
services:
  - {name: view, args: ["--zenoh", "deploy/zenoh/secure/viewer.json5", "{view_flag}"], when: view_flag, on_exit: respawn}
