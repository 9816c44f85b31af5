# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: corridor
description: >-
  A 1.0 m corridor (0.19 m each side of the chair) that bends 45 degrees to the left
  after 4.5 m. The walls are the solid blocks either side of it.
world: {size: [10.0, 6.0], walls: true}
obstacles:
  # centre line (0, -2) -> (5, -2) -> (8, 1); walls 0.5 m either side of it
  - name: block-inner
    polygon: [[0.0, -1.5], [4.793, -1.5], [9.293, 3.0], [0.0, 3.0]]
    z: [0.0, 2.0]
  - name: block-outer
    polygon: [[0.0, -3.0], [10.0, -3.0], [10.0, 2.293], [5.207, -2.5], [0.0, -2.5]]
    z: [0.0, 2.0]
start: [1.0, -2.0, 0.0]
route: [[1.0, -2.0], [5.0, -2.0], [7.5, 0.5]]
goal: {center: [7.5, 0.5], radius: 0.4}
time_limit: 60
