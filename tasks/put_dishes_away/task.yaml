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
# Thin plates stacked three high need a finer physics step than the 60 Hz default. Assisted grasps: the
# operator's recording holds both plates by friction (3 of 3 operator seeds), but the generator's
# motions do not: with physical grasps D0 attempts 0-4 (seed 0) all failed, plate_a or plate_b slipping
# out of the rim pinch in 65 of the search's executions (arm paths to a pregrasp, the move to the
# driving pose, the gaze while driving; attempt 2 the same with arm_speed 0.25 and drive_speed
# 0.4); see the README, "Grasping".
sim: {physics_hz: 120, grasp_mode: assisted}
source_demo: source_demo.hdf5
# Steps below are written by tools/record_source_demo.py from the recorded demo.
annotation:
  phases:
    - type: uncoordinated
      left: null
      right: {object_ref: plate_a, attached_obj: null, mp_end_step: 462, subtask_term_step: 621, retract_type: no_retract, symmetric_object: true}
    - type: uncoordinated
      left: {object_ref: plate_b, attached_obj: null, mp_end_step: 649, subtask_term_step: 808, retract_type: retract_to_canonical_pose_maintain_orn, symmetric_object: true}
      right: null
    - type: uncoordinated
      left: {object_ref: plate_c, attached_obj: plate_b, mp_end_step: 1604, subtask_term_step: 1921, retract_type: no_retract, symmetric_object: true}
      right: null
    - type: uncoordinated
      left: null
      right: {object_ref: plate_b, attached_obj: plate_a, mp_end_step: 2108, subtask_term_step: 2442, retract_type: retract_to_start_of_arm_mp, symmetric_object: true}
