# pick_cup: drive from the middle of the room to the dining table and lift the cup with the left arm.
name: pick_cup
description: Navigate to the dining table and lift the cup above it.
robot: r1
scene: apartment
robot_start: {base: [0.0, 0.0, 0.0], keyframe: canonical}
objects:
  - {name: cup, kind: cup, surface: dining_table/top, at: [-0.35, 0.1], yaw_deg: 0}
success: {predicate: lifted, object: cup, height_m: 0.10}
randomization:
  D0: {objects: {cup: {shift_m: 0.15, yaw_deg: 15}}}
  D1: {objects: {cup: {surface: dining_table/top, yaw_deg: 180}}}
  D2:
    extends: D1
    floor_obstacles: {count: [1, 4], distance_m: [0.1, 1.0], near: cup, kinds: [chair, box, plant_pot, bin]}
    clutter: {count: [1, 3], within_m: 0.4, near: cup, kinds: [bottle, book, box]}
source_demo: source_demo.hdf5
# Steps below are written by tools/record_source_demo.py from the recorded demo.
annotation:
  phases:
    - type: uncoordinated
      left: {object_ref: cup, attached_obj: null, mp_end_step: 462, subtask_term_step: 654, retract_type: no_retract, symmetric_object: false}
      right: null
