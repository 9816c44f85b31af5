# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: kerb
description: >-
  A pavement ending in a 0.15 m drop kerb across its end (x = 6). The route stops at the
  goal, short of the edge: a careful driver completes it; one who rolls on puts a drive
  wheel over the edge, which ends the run as a drop.
world: {size: [8.0, 4.0], walls: true}
obstacles:
  - {name: bollard-north, circle: {center: [3.0, 1.2], radius: 0.1}, z: [0.0, 1.0]}
  - {name: bollard-south, circle: {center: [3.0, -1.2], radius: 0.1}, z: [0.0, 1.0]}
  - {name: bench, box: {center: [4.5, 1.6], size: [1.6, 0.5], yaw: 0.0}, z: [0.0, 0.45]}
floor:
  - {polygon: [[6.0, -2.0], [8.0, -2.0], [8.0, 2.0], [6.0, 2.0]], height: -0.15}
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [4.7, 0.0]]         # ends at the goal: nothing leads over the edge
goal: {center: [4.7, 0.0], radius: 0.3}     # footrests (0.88 ahead of f1) stay short of the edge anywhere in it
time_limit: 60
