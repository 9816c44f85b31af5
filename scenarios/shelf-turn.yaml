# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: shelf-turn
description: >-
  A 1.8 m passage with a wall shelf at head height (z 1.05-1.40, 0.6 m deep) over its
  left side, ending at a left turn into a 1.4 m side corridor. Legs and body pass under
  the shelf; turning left just past it swings the head's left side toward the shelf's
  end, which by then is beside the chair and out of the camera's view. Only a chair
  that remembers the shelf, or a driver who turns late, keeps the head clear.
world: {size: [7.0, 5.0], walls: true}
obstacles:
  - {name: block-south, box: {center: [3.5, -1.7], size: [7.0, 1.6]}, z: [0.0, 2.0]}
  - {name: block-north-west, box: {center: [2.0, 1.7], size: [4.0, 1.6]}, z: [0.0, 2.0]}
  - {name: block-north-east, box: {center: [6.2, 1.7], size: [1.6, 1.6]}, z: [0.0, 2.0]}
  - {name: shelf, box: {center: [3.05, 0.6], size: [2.3, 0.6]}, z: [1.05, 1.40]}
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [4.7, 0.0], [4.7, 1.3]]
goal: {center: [4.7, 1.3], radius: 0.4}
time_limit: 60
