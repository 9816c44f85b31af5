# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The default stack: the sim world, a virtual driver, the local router.
# Services start in this order and stop in the reverse. `{name}` fields are filled from
# `make up` variables (SCENARIO, DRIVER, ASSIST, RECORD, VIEW); `when` skips an entry
# unless that variable is set. `view_flag` is the view's one flag (--out=FILE, --live or
# --web); `interactive` is true for a person driving (keyboard, joystick, serial:...).
# `on_exit` says what a death does (docs/safety.md, "Supervision"): `stop` (the default,
# every service on the control path here) stops the chair and the stack; `respawn`
# restarts it with back-off: the recorder and the viewer, while the chair drives on (a
# control-path service may say `respawn` too: the chair stops until it is back).
name: sim
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record, on_exit: respawn}
  - {name: sim, args: ["--set", "scenario={scenario}", "--set", "interactive={interactive}"]}
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: motor, args: ["--set", "output=sim"]}
  - {name: joystick, args: ["--set", "source={driver}", "--set", "scenario={scenario}"]}
  - {name: view, args: ["{view_flag}"], when: view_flag, on_exit: respawn}
