# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: posts-pivot
description: >-
  Bollards (0.06 m radius, 1.0 m high) along both sides of a 1.3 m lane; at its end the
  route turns right through a 1.2 m gap in the right-hand row. A tight turn there
  swings the rear's left corner toward the bollards on the left and the footrests
  toward the gap's posts; turning on the spot at the right place clears all of them.
world: {size: [7.0, 5.0], walls: true}
obstacles:
  - {name: post-l1, circle: {center: [1.6, 0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-l2, circle: {center: [2.6, 0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-l3, circle: {center: [3.6, 0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-l4, circle: {center: [4.6, 0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-r1, circle: {center: [1.6, -0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-r2, circle: {center: [2.75, -0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-r3, circle: {center: [4.25, -0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-r4, circle: {center: [5.3, -0.65], radius: 0.06}, z: [0.0, 1.0]}
  - {name: post-end, circle: {center: [5.3, 0.0], radius: 0.06}, z: [0.0, 1.0]}
start: [0.8, 0.0, 0.0]
route: [[0.8, 0.0], [3.5, 0.0], [3.5, -1.3]]
goal: {center: [3.5, -1.3], radius: 0.4}
time_limit: 60
