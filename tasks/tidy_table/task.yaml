# tidy_table: take the teacup from the bar counter, cross the room and put it into the sink.
name: tidy_table
description: Move the teacup from the bar counter into the sink across the room.
robot: r1
scene: apartment
robot_start: {base: [0.0, 0.0, 0.0], keyframe: canonical}
objects:
  - {name: teacup, kind: teacup, surface: bar_counter/top, at: [0.3, 0.0], yaw_deg: 0}
success: {predicate: inside, object: teacup, container: sink/basin, depth_m: 0.22}
randomization:
  D0: {objects: {teacup: {shift_m: 0.15, yaw_deg: 15}}}
  D1: {objects: {teacup: {surface: bar_counter/top, yaw_deg: 180}}}
  D2:
    extends: D1
    floor_obstacles: {count: [1, 4], distance_m: [0.1, 1.0], near: teacup, kinds: [chair, box, plant_pot, bin]}
    clutter: {count: [1, 3], within_m: 0.5, near: teacup, kinds: [bottle, book, box]}
source_demo: source_demo.hdf5
# Steps below are written by tools/record_source_demo.py from the recorded demo.
annotation:
  phases:
    - type: uncoordinated
      left: {object_ref: teacup, attached_obj: null, mp_end_step: 555, subtask_term_step: 768, retract_type: retract_to_canonical_pose_maintain_orn, symmetric_object: false}
      right: null
    - type: uncoordinated
      left: {object_ref: sink, attached_obj: teacup, mp_end_step: 2010, subtask_term_step: 2340, retract_type: no_retract, symmetric_object: false}
      right: null
