# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: dead-end
description: >-
  Drive forward into a 1.0 m wide dead end (0.19 m either side of the chair), stop short
  of its end wall, then reverse out and round to the right without turning round. On
  the way back the rear leads: the LIDAR and the camera look the other way, so the walls
  and the bin beside the mouth act only if they were remembered on the way in.
world: {size: [8.0, 4.0], walls: true}
obstacles:
  - {name: block-north, box: {center: [6.0, 1.25], size: [4.0, 1.5]}, z: [0.0, 2.0]}
  - {name: block-south, box: {center: [6.0, -1.25], size: [4.0, 1.5]}, z: [0.0, 2.0]}
  - {name: end-wall, box: {center: [7.2, 0.0], size: [1.6, 1.0]}, z: [0.0, 2.0]}
  - {name: bin, circle: {center: [2.9, 0.75], radius: 0.2}, z: [0.0, 0.65]}
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [5.4, 0.0], [3.2, 0.0, reverse], [1.9, -1.0, reverse]]
goal: {center: [1.9, -1.0], radius: 0.4}
time_limit: 90
