# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# The default stack: the sim world, a virtual driver, the local router.
# Services start in this order and stop in the reverse. `{name}` fields are filled from
# `make up` variables (SCENARIO, DRIVER, ASSIST, RECORD, VIEW); `when` skips an entry
# unless that variable is set. `view_flag` is the view's one flag (--out=FILE or --live).
name: sim
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record}
  - {name: sim, args: ["--set", "scenario={scenario}"]}
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: motor, args: ["--set", "output=sim"]}
  - {name: joystick, args: ["--set", "source={driver}", "--set", "scenario={scenario}"]}
  - {name: view, args: ["{view_flag}"], when: view_flag}
