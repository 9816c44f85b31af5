# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: pavement-kerb
description: >-
  A 1.3 m pavement between a building wall (north) and a 0.12 m kerb down to the road
  (south), 0.6 m right of the route. A bin, a bench and a sign post on the wall side push
  the route toward the kerb; a drive wheel over the edge ends the run as a drop. The
  edge beside the chair is out of the camera's view: it was seen ahead, then remembered.
world: {size: [11.0, 4.0], walls: true}
obstacles:
  - {name: building, box: {center: [5.5, 1.35], size: [11.0, 1.3]}, z: [0.0, 2.0]}
  - {name: bin, circle: {center: [3.0, 0.5], radius: 0.2}, z: [0.0, 0.65]}
  - {name: bench, box: {center: [6.0, 0.5], size: [1.4, 0.4]}, z: [0.0, 0.45]}
  - {name: sign-post, circle: {center: [8.5, 0.55], radius: 0.05}, z: [0.0, 2.0]}
floor:
  - {polygon: [[0.0, -2.0], [11.0, -2.0], [11.0, -0.6], [0.0, -0.6]], height: -0.12}
start: [0.8, 0.1, 0.0]
route: [[0.8, 0.1], [1.8, 0.1], [2.6, -0.07], [3.4, -0.07], [4.2, 0.1], [4.4, 0.1], [5.0, -0.07], [7.0, -0.07], [7.6, 0.1], [10.2, 0.1]]
goal: {center: [10.2, 0.1], radius: 0.4}
time_limit: 60
