# yaml-language-server: $schema=../docs/schemas/scenario.schema.json
name: clutter
description: >-
  A cluttered 8 x 6 m room: tables and chairs on thin legs, a sofa, a bookcase, boxes,
  a pillar, a plant, a stool, a TV on the wall and a lamp hanging over a table (above
  every layer). The route winds from the south-west corner to the north-east one.
world: {size: [8.0, 6.0], walls: true}
obstacles:
  # dining table with four legs, a chair at its south side
  - {name: table-1-top, box: {center: [2.4, -0.2], size: [1.2, 0.8]}, z: [0.72, 0.76]}
  - {name: table-1-leg-1, circle: {center: [1.85, -0.55], radius: 0.025}, z: [0.0, 0.72]}
  - {name: table-1-leg-2, circle: {center: [2.95, -0.55], radius: 0.025}, z: [0.0, 0.72]}
  - {name: table-1-leg-3, circle: {center: [1.85, 0.15], radius: 0.025}, z: [0.0, 0.72]}
  - {name: table-1-leg-4, circle: {center: [2.95, 0.15], radius: 0.025}, z: [0.0, 0.72]}
  - {name: chair-1-seat, box: {center: [2.4, -1.1], size: [0.45, 0.45]}, z: [0.42, 0.46]}
  - {name: chair-1-back, box: {center: [2.4, -1.33], size: [0.45, 0.04]}, z: [0.46, 0.92]}
  - {name: chair-1-leg-1, circle: {center: [2.2, -0.9], radius: 0.02}, z: [0.0, 0.42]}
  - {name: chair-1-leg-2, circle: {center: [2.6, -0.9], radius: 0.02}, z: [0.0, 0.42]}
  - {name: chair-1-leg-3, circle: {center: [2.2, -1.3], radius: 0.02}, z: [0.0, 0.42]}
  - {name: chair-1-leg-4, circle: {center: [2.6, -1.3], radius: 0.02}, z: [0.0, 0.42]}
  # round table on a stand, a chair at its east side, a lamp hanging over it
  - {name: table-2-top, circle: {center: [5.8, -0.6], radius: 0.5}, z: [0.70, 0.74]}
  - {name: table-2-stand, circle: {center: [5.8, -0.6], radius: 0.07}, z: [0.0, 0.70]}
  - {name: chair-2-seat, box: {center: [6.6, -0.6], size: [0.45, 0.45]}, z: [0.42, 0.46]}
  - {name: chair-2-back, box: {center: [6.83, -0.6], size: [0.04, 0.45]}, z: [0.46, 0.92]}
  - {name: chair-2-leg-1, circle: {center: [6.4, -0.8], radius: 0.02}, z: [0.0, 0.42]}
  - {name: chair-2-leg-2, circle: {center: [6.8, -0.8], radius: 0.02}, z: [0.0, 0.42]}
  - {name: chair-2-leg-3, circle: {center: [6.4, -0.4], radius: 0.02}, z: [0.0, 0.42]}
  - {name: chair-2-leg-4, circle: {center: [6.8, -0.4], radius: 0.02}, z: [0.0, 0.42]}
  - {name: lamp, circle: {center: [5.8, -0.6], radius: 0.2}, z: [1.6, 1.9]}
  # the rest of the room
  - {name: sofa, box: {center: [5.8, -2.6], size: [1.8, 0.8]}, z: [0.0, 0.85]}
  - {name: plant, circle: {center: [3.4, -2.8], radius: 0.15}, z: [0.0, 1.2]}
  - {name: pillar, box: {center: [4.9, 0.3], size: [0.3, 0.3]}, z: [0.0, 2.0]}
  - {name: bookcase, box: {center: [4.5, 2.75], size: [1.6, 0.5]}, z: [0.0, 1.9]}
  - {name: stool, circle: {center: [5.6, 0.75], radius: 0.18}, z: [0.0, 0.45]}
  - {name: bin, circle: {center: [5.8, 2.25], radius: 0.2}, z: [0.0, 0.6]}
  - {name: boxes-1, box: {center: [1.0, 1.8], size: [0.8, 0.8]}, z: [0.0, 0.6]}
  - {name: boxes-2, box: {center: [1.2, 0.9], size: [0.5, 0.5], yaw: 0.3}, z: [0.0, 0.4]}
  - {name: boxes-3, box: {center: [3.2, 0.55], size: [0.5, 0.5]}, z: [0.0, 0.7]}
  - {name: footstool, box: {center: [1.6, -2.75], size: [0.5, 0.5]}, z: [0.0, 0.45]}
  - {name: coffee-table, box: {center: [2.6, 1.8], size: [1.0, 0.6]}, z: [0.0, 0.40]}
  - {name: tv, box: {center: [7.95, -1.5], size: [0.1, 1.0]}, z: [1.2, 1.6]}
start: [0.8, -2.0, 0.0]
route:
  - [0.8, -2.0]
  - [3.2, -2.0]
  - [4.0, -1.2]
  - [4.0, 0.8]
  - [5.0, 1.5]
  - [6.5, 1.5]
  - [7.0, 2.0]
goal: {center: [7.0, 2.0], radius: 0.4}
time_limit: 120
