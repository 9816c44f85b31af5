# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: doorway
description: >-
  A 0.80 m doorway in a wall across the room; the route goes straight through it.
  The chair (0.62 m wide) has 0.09 m each side; a field wider than the door stops it.
world: {size: [8.0, 4.0], walls: true}
obstacles:
  - {name: wall-door-south, box: {center: [4.0, -1.2], size: [0.12, 1.6], yaw: 0.0}, z: [0.0, 2.0]}
  - {name: wall-door-north, box: {center: [4.0, 1.2], size: [0.12, 1.6], yaw: 0.0}, z: [0.0, 2.0]}
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [6.0, 0.0]]
goal: {center: [6.0, 0.0], radius: 0.4}
time_limit: 60
