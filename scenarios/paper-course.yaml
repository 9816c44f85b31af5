# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: paper-course
description: >-
  The paper's course (Fig. 6): a 10 x 8 m maze of three lanes joined by two U-turns,
  with boxes, tables, chairs and bins narrowing the lanes to 1.2-1.5 m in places and
  forcing slaloms. Route about 24 m; about 30 s unassisted at 0.8 m/s.
world: {size: [10.0, 8.0], walls: true}
obstacles:
  # maze walls: lane A (y -4..-1.4) east, U-turn round x 8.2, lane B (-1.3..1.3) west,
  # U-turn round x 1.8, lane C (1.4..4) east
  - {name: wall-a, box: {center: [4.1, -1.35], size: [8.2, 0.1]}, z: [0.0, 2.0]}
  - {name: wall-b, box: {center: [5.9, 1.35], size: [8.2, 0.1]}, z: [0.0, 2.0]}
  # lane A
  - {name: boxes-a1, box: {center: [2.9, -3.45], size: [0.7, 1.1]}, z: [0.0, 0.6]}
  - {name: table-a-top, box: {center: [5.5, -1.85], size: [1.4, 0.8]}, z: [0.70, 0.75]}
  - {name: table-a-leg-1, circle: {center: [4.85, -2.2], radius: 0.025}, z: [0.0, 0.70]}
  - {name: table-a-leg-2, circle: {center: [6.15, -2.2], radius: 0.025}, z: [0.0, 0.70]}
  - {name: table-a-leg-3, circle: {center: [4.85, -1.5], radius: 0.025}, z: [0.0, 0.70]}
  - {name: table-a-leg-4, circle: {center: [6.15, -1.5], radius: 0.025}, z: [0.0, 0.70]}
  - {name: bin-a, circle: {center: [5.5, -3.7], radius: 0.2}, z: [0.0, 0.65]}
  - {name: chair-a-seat, box: {center: [6.8, -3.55], size: [0.45, 0.45]}, z: [0.40, 0.45]}
  - {name: chair-a-back, box: {center: [6.8, -3.79], size: [0.45, 0.04]}, z: [0.45, 0.90]}
  - {name: chair-a-leg-1, circle: {center: [6.6, -3.35], radius: 0.02}, z: [0.0, 0.40]}
  - {name: chair-a-leg-2, circle: {center: [7.0, -3.35], radius: 0.02}, z: [0.0, 0.40]}
  - {name: chair-a-leg-3, circle: {center: [6.6, -3.75], radius: 0.02}, z: [0.0, 0.40]}
  - {name: chair-a-leg-4, circle: {center: [7.0, -3.75], radius: 0.02}, z: [0.0, 0.40]}
  - {name: boxes-a2, box: {center: [6.8, -1.75], size: [0.6, 0.6]}, z: [0.0, 0.5]}
  # lane B
  - {name: boxes-b1, box: {center: [7.0, 0.75], size: [0.8, 1.1]}, z: [0.0, 0.8]}
  - {name: cabinet-b2, box: {center: [4.6, -0.85], size: [0.8, 0.9]}, z: [0.0, 1.2]}
  - {name: bin-b, circle: {center: [4.6, 1.05], radius: 0.22}, z: [0.0, 0.65]}
  - {name: chair-b-seat, box: {center: [3.2, -1.05], size: [0.45, 0.45]}, z: [0.40, 0.45]}
  - {name: chair-b-back, box: {center: [3.2, -1.26], size: [0.45, 0.04]}, z: [0.45, 0.90]}
  - {name: chair-b-leg-1, circle: {center: [3.0, -0.85], radius: 0.02}, z: [0.0, 0.40]}
  - {name: chair-b-leg-2, circle: {center: [3.4, -0.85], radius: 0.02}, z: [0.0, 0.40]}
  - {name: chair-b-leg-3, circle: {center: [3.0, -1.25], radius: 0.02}, z: [0.0, 0.40]}
  - {name: chair-b-leg-4, circle: {center: [3.4, -1.25], radius: 0.02}, z: [0.0, 0.40]}
  # lane C
  - {name: table-c-top, circle: {center: [3.3, 3.35], radius: 0.55}, z: [0.70, 0.75]}
  - {name: table-c-stand, circle: {center: [3.3, 3.35], radius: 0.08}, z: [0.0, 0.70]}
  - {name: boxes-c1, box: {center: [5.6, 1.8], size: [0.7, 0.8]}, z: [0.0, 0.7]}
  - {name: bin-c, circle: {center: [5.6, 3.75], radius: 0.22}, z: [0.0, 0.65]}
start: [1.0, -2.7, 0.0]
route:
  - [1.0, -2.7]
  - [2.3, -2.2]
  - [3.6, -2.2]
  - [4.5, -2.85]
  - [6.2, -2.85]
  - [7.4, -2.65]
  - [8.2, -2.2]
  - [8.8, -1.95]
  - [9.05, -1.35]
  - [8.8, -0.75]
  - [8.2, -0.5]
  - [6.2, -0.5]
  - [5.6, 0.2]
  - [4.0, 0.2]
  - [2.6, 0.5]
  - [1.8, 0.5]
  - [1.2, 0.75]
  - [0.95, 1.35]
  - [1.2, 1.95]
  - [1.8, 2.2]
  - [3.8, 2.2]
  - [4.8, 2.87]
  - [6.4, 2.87]
goal: {center: [6.4, 2.87], radius: 0.4}
time_limit: 180
