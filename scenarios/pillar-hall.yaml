# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: pillar-hall
description: >-
  A hall lined with slim pillars (0.05-0.08 m radius, floor to ceiling): the route runs
  down a 1.3 m aisle between two rows, then slaloms through a row of three standing
  in the middle. Nothing is in the way of a chair on the route, but every pillar is
  near it: a field that damps for the nearest obstacle slows the chair the whole way.
world: {size: [12.0, 5.0], walls: true}
obstacles:
  - {name: pillar-n1, circle: {center: [2.0, 0.65], radius: 0.06}, z: [0.0, 2.0]}
  - {name: pillar-n2, circle: {center: [3.5, 0.65], radius: 0.06}, z: [0.0, 2.0]}
  - {name: pillar-n3, circle: {center: [5.0, 0.65], radius: 0.06}, z: [0.0, 2.0]}
  - {name: pillar-s1, circle: {center: [2.0, -0.65], radius: 0.06}, z: [0.0, 2.0]}
  - {name: pillar-s2, circle: {center: [3.5, -0.65], radius: 0.06}, z: [0.0, 2.0]}
  - {name: pillar-s3, circle: {center: [5.0, -0.65], radius: 0.06}, z: [0.0, 2.0]}
  - {name: pillar-m1, circle: {center: [7.0, 0.0], radius: 0.08}, z: [0.0, 2.0]}
  - {name: pillar-m2, circle: {center: [8.6, 0.0], radius: 0.05}, z: [0.0, 2.0]}
  - {name: pillar-m3, circle: {center: [10.2, 0.0], radius: 0.08}, z: [0.0, 2.0]}
start: [0.8, 0.0, 0.0]
route: [[0.8, 0.0], [5.8, 0.0], [7.0, 0.75], [7.8, 0.0], [8.6, -0.75], [9.4, 0.0], [10.2, 0.8], [11.2, 0.8]]
goal: {center: [11.2, 0.8], radius: 0.4}
time_limit: 60
