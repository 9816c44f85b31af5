# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: bin-turn
description: >-
  A 1.4 m corridor turning right by 90 degrees, with a bin (0.2 m radius, 0.65 m high)
  standing in the inside corner. Cutting the corner brings the chair's right side and
  its rear corner round onto the bin, which by then is beside the chair.
world: {size: [7.0, 7.0], walls: true}
obstacles:
  - {name: block-north, box: {center: [3.5, 2.4], size: [7.0, 2.2]}, z: [0.0, 2.0]}
  - {name: block-inner, box: {center: [1.95, -1.8], size: [3.9, 3.4]}, z: [0.0, 2.0]}
  - {name: block-east, box: {center: [6.15, -1.1], size: [1.7, 4.8]}, z: [0.0, 2.0]}
  - {name: bin, circle: {center: [4.15, -0.35], radius: 0.2}, z: [0.0, 0.65]}
start: [0.8, 0.6, 0.0]
route: [[0.8, 0.6], [4.7, 0.6], [4.7, -2.2]]
goal: {center: [4.7, -2.2], radius: 0.4}
time_limit: 60
