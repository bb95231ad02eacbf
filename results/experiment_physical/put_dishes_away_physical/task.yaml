# put_dishes_away: pick two plates off the countertop, one per arm, and stack them on the plate on the shelf.
name: put_dishes_away
description: Stack two plates from the countertop onto the plate on the shelf, one arm each.
robot: r1
scene: apartment
robot_start: {base: [0.0, 0.0, 0.0], keyframe: canonical}
objects:
  - {name: plate_a, kind: plate, surface: countertop/top, at: [0.25, -0.1], yaw_deg: 0}
  - {name: plate_b, kind: plate, surface: countertop/top, at: [-0.25, -0.1], yaw_deg: 0}
  - {name: plate_c, kind: plate, surface: shelf/board2, at: [0.0, -0.06], yaw_deg: 0}
success: {predicate: stacked, objects: [plate_c, plate_b, plate_a]}
randomization:
  D0: {objects: {plate_a: {shift_m: 0.10, yaw_deg: 15}, plate_b: {shift_m: 0.10, yaw_deg: 15}}}
  D1: {objects: {plate_a: {surface: countertop/top, yaw_deg: 180}, plate_b: {surface: countertop/top, yaw_deg: 180}}}
  D2:
    extends: D1
    floor_obstacles: {count: [1, 4], distance_m: [0.1, 1.0], near: plate_a, kinds: [chair, box, plant_pot, bin]}
    clutter: {count: [1, 3], within_m: 0.45, near: plate_a, kinds: [bottle, book, box]}
# Thin plates stacked three high need a finer physics step than the 60 Hz default.
# This copy of tasks/put_dishes_away generates with physical grasps, from a source demo recorded with
# them (tools/record_source_demo.py --task put_dishes_away --seed 1, with this file's sim line, at
# c093887): the put_dishes_away rows of README's physical grid. Run it as
#   python -m momagen.search --task results/experiment_physical/put_dishes_away_physical --level D0
sim: {physics_hz: 120}
source_demo: source_demo.hdf5
# Steps below are written by tools/record_source_demo.py from the recorded demo.
annotation:
  phases:
    - type: uncoordinated
      left: null
      right: {object_ref: plate_a, attached_obj: null, mp_end_step: 485, subtask_term_step: 644, retract_type: no_retract, symmetric_object: true}
    - type: uncoordinated
      left: {object_ref: plate_b, attached_obj: null, mp_end_step: 667, subtask_term_step: 826, retract_type: retract_to_canonical_pose_maintain_orn, symmetric_object: true}
      right: null
    - type: uncoordinated
      left: {object_ref: plate_c, attached_obj: plate_b, mp_end_step: 1626, subtask_term_step: 1947, retract_type: no_retract, symmetric_object: true}
      right: null
    - type: uncoordinated
      left: null
      right: {object_ref: plate_b, attached_obj: plate_a, mp_end_step: 2156, subtask_term_step: 2490, retract_type: retract_to_start_of_arm_mp, symmetric_object: true}
