# yaml-language-server: $schema=../../docs/schemas/stack.schema.json
# A recording in place of the sim: `make up PROFILE=replay FILE=run.mcap` (up --file).
# The replay publishes the recorded sensors, joystick, motor/state and sim/truth with
# their original timing and fresh stamps; perception, arbiter and motor run live on them,
# so a changed parameter or a new build can be judged against the recorded drive. No sim
# and no joystick service: the recording carries the joystick. The recorded
# arbiter/command and motor/command are not replayed (the live ones are recomputed).
# The replay starts last, once its consumers are up, so they see it from its first
# message; it exits 0 at the end of the file, which ends the run (ends_run). `{name}`, `when` and `view_flag` as in
# sim.yaml.
name: replay
services:
  - {name: router}
  - {name: record, args: ["--out", "{record}"], when: record, on_exit: respawn}
  - {name: perception}
  - {name: arbiter, args: ["--set", "mode={assist}"]}
  - {name: motor, args: ["--set", "output=sim"]}
  - {name: view, args: ["{view_flag}"], when: view_flag, on_exit: respawn}
  - {name: replay, args: ["{file}"], needs: file, ends_run: true}
