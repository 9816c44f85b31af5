# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: desk-approach
description: Drive up to a desk. The legs pass under it; the body stops at the edge.
world: {size: [8.0, 5.0], walls: true}
obstacles:
  - {name: desk-top, box: {center: [5.0, 0.0], size: [0.8, 1.6], yaw: 0.0}, z: [0.70, 0.75]}
  - {name: desk-leg-left-front, circle: {center: [4.65, 0.75], radius: 0.03}, z: [0.0, 0.70]}
  - {name: desk-leg-right-front, circle: {center: [4.65, -0.75], radius: 0.03}, z: [0.0, 0.70]}
  - {name: desk-leg-left-rear, circle: {center: [5.35, 0.75], radius: 0.03}, z: [0.0, 0.70]}
  - {name: desk-leg-right-rear, circle: {center: [5.35, -0.75], radius: 0.03}, z: [0.0, 0.70]}
  - {name: pillar, polygon: [[2, 2], [2.3, 2], [2.3, 2.3]], z: [0.0, 2.0]}
start: [1.0, 0.0, 0.0]
route: [[1.0, 0.0], [4.9, 0.0]]
goal: {center: [3.95, 0.0], radius: 0.3}
time_limit: 120
