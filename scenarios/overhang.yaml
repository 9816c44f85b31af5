# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: overhang
description: >-
  A passage beside a low counter, with a wall-mounted shelf at head height
  (z 1.05-1.40) over its left half. Legs and body pass under the shelf; following the
  route, the head hits its end. The LIDAR slice (z 0.25) never sees it; there is room
  to the right (0.34 m) to pass it with the head clear.
world: {size: [8.0, 3.0], walls: true}
obstacles:
  - {name: shelf, box: {center: [4.25, 1.0], size: [1.5, 1.0], yaw: 0.0}, z: [1.05, 1.40]}
  - {name: counter, box: {center: [4.25, -0.95], size: [4.5, 1.1], yaw: 0.0}, z: [0.0, 0.90]}
  - {name: bin, circle: {center: [6.6, 1.2], radius: 0.2}, z: [0.0, 0.6]}
start: [1.0, 0.45, 0.0]
route: [[1.0, 0.45], [6.8, 0.45]]
goal: {center: [6.8, 0.45], radius: 0.4}
time_limit: 60
