# The household layout shared by the four tasks: one 8 m x 6 m room with a kitchen along the
# north wall (countertop, sink, shelf), a bar counter on the west side and a dining table in the
# south-east. Task files add their objects on these surfaces (see tasks/<name>/task.yaml).
robot: {base: [0.0, 0.0, 0.0], keyframe: canonical}
bodies:
  - {name: floor, kind: floor, pose: [0.0, 0.0, 0.0, 0.0], params: {size: [8.0, 6.0]}}
  - {name: wall_north, kind: wall, pose: [0.0, 3.05, 0.0, 0.0], params: {size: [8.2, 0.1, 2.6]}}
  - {name: wall_south, kind: wall, pose: [0.0, -3.05, 0.0, 0.0], params: {size: [8.2, 0.1, 2.6]}}
  - {name: wall_east, kind: wall, pose: [4.05, 0.0, 0.0, 1.5707963], params: {size: [6.0, 0.1, 2.6]}}
  - {name: wall_west, kind: wall, pose: [-4.05, 0.0, 0.0, 1.5707963], params: {size: [6.0, 0.1, 2.6]}}
  - {name: countertop, kind: counter, pose: [0.9, 2.7, 0.0, 0.0], params: {size: [2.2, 0.6], height: 0.9}}
  - {name: sink, kind: sink, pose: [2.55, 2.7, 0.0, 0.0], params: {size: [1.1, 0.6], height: 0.9}}
  - {name: shelf, kind: shelf, pose: [-1.3, 2.78, 0.0, 0.0], params: {size: [0.9, 0.44, 1.6], boards: 4}}
  - {name: bar_counter, kind: counter, pose: [-3.1, -0.6, 0.0, 1.5707963], params: {size: [1.8, 0.5], height: 1.0}}
  - {name: dining_table, kind: table, pose: [2.2, -1.7, 0.0, 0.0], params: {size: [1.2, 0.8], height: 0.75}}
