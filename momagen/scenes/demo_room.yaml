# A furnished room for the scripted demo, the core benchmark and the backend tests.
# The robot starts south-west of the dining table; the demo drives it there to pick the cup.
robot: {base: [-1.4, -1.0, 0.6], keyframe: canonical}
bodies:
  - {name: floor, kind: floor, pose: [0.0, 0.0, 0.0, 0.0], params: {size: [8.0, 7.0]}}
  - {name: wall_north, kind: wall, pose: [0.0, 3.5, 0.0, 0.0], params: {size: [8.0, 0.1, 2.6]}}
  - {name: wall_south, kind: wall, pose: [0.0, -3.5, 0.0, 0.0], params: {size: [8.0, 0.1, 2.6]}}
  - {name: wall_east, kind: wall, pose: [4.0, 0.0, 0.0, 1.5707963], params: {size: [7.0, 0.1, 2.6]}}
  - {name: wall_west, kind: wall, pose: [-4.0, 0.0, 0.0, 1.5707963], params: {size: [7.0, 0.1, 2.6]}}
  - {name: table, kind: table, pose: [1.05, 0.0, 0.0, 0.0], params: {size: [0.8, 1.2], height: 0.75}}
  - {name: cup, kind: cup, pose: [0.8, 0.2, 0.75, 0.0]}
  - {name: counter, kind: counter, pose: [0.5, 3.1, 0.0, 0.0], params: {size: [2.0, 0.6], height: 0.9}}
  - {name: sink, kind: sink, pose: [2.0, 3.1, 0.0, 0.0], params: {size: [1.0, 0.6], height: 0.9}}
  - {name: shelf, kind: shelf, pose: [-2.5, 3.2, 0.0, 0.0], params: {size: [0.9, 0.4, 1.6]}}
  - {name: plate, kind: plate, pose: [0.3, 3.0, 0.9, 0.0]}
  - {name: bar_counter, kind: counter, pose: [-2.0, -2.0, 0.0, 1.5707963], params: {size: [1.6, 0.5], height: 1.0}}
  - {name: chair, kind: chair, pose: [1.6, -0.9, 0.0, 3.14159]}
  - {name: plant, kind: plant_pot, pose: [-3.4, -3.0, 0.0, 0.0]}
