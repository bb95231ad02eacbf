# clean_frying_pan: hold the pan with the right hand, take the brush with the left and scrub the dust off.
name: clean_frying_pan
description: Scrub the dust out of the frying pan with the brush, using both arms together.
robot: r1
scene: apartment
robot_start: {base: [0.0, 0.0, 0.0], keyframe: canonical}
objects:
  - {name: frying_pan, kind: frying_pan, surface: countertop/top, at: [0.1, -0.13], yaw_deg: 0}
  - {name: brush, kind: brush, surface: countertop/top, at: [-0.1, -0.18], yaw_deg: 90}
success: {predicate: dust_removed, object: frying_pan, tool: brush, count: 16, radius_m: 0.09, fraction: 0.8}
randomization:
  D0: {objects: {frying_pan: {shift_m: 0.15, yaw_deg: 15}, brush: {shift_m: 0.15, yaw_deg: 15}}}
  D1: {objects: {frying_pan: {surface: countertop/top, yaw_deg: 180}, brush: {surface: countertop/top, yaw_deg: 180}}}
  D2:
    extends: D1
    floor_obstacles: {count: [1, 4], distance_m: [0.1, 1.0], near: frying_pan, kinds: [chair, box, plant_pot, bin]}
    clutter: {count: [1, 3], within_m: 0.45, near: frying_pan, kinds: [bottle, book, box]}
# Assisted grasps (a fixed joint once both fingers touch): held by friction alone, the 0.8 kg pan
# hangs at the end of its handle with 2.2 N m about the fingers' closing axis, where only their
# torsional friction holds it (2 fingers x 0.018 m x 60 N, about 2.2 N m), and pressing the brush on it makes it slip or
# the brush turn; no physical recording scrubbed 80 % of the dust (0 of 3 operator seeds at each of
# contact_erp 0.1, 0.2, 0.3, 0.5; see the README, "Grasping").
sim: {grasp_mode: assisted}
source_demo: source_demo.hdf5
# Steps below are written by tools/record_source_demo.py from the recorded demo.
annotation:
  phases:
    - type: uncoordinated
      left: null
      right: {object_ref: frying_pan, attached_obj: null, mp_end_step: 476, subtask_term_step: 615, retract_type: no_retract, symmetric_object: false}
    - type: uncoordinated
      left: {object_ref: brush, attached_obj: null, mp_end_step: 664, subtask_term_step: 823, retract_type: no_retract, symmetric_object: false}
      right: {object_ref: frying_pan, attached_obj: frying_pan, mp_end_step: 615, subtask_term_step: 615, retract_type: no_retract, symmetric_object: false}
    - type: coordinated
      left: {object_ref: robot, attached_obj: brush, mp_end_step: 1037, subtask_term_step: 1906, retract_type: retract_to_canonical_pose_maintain_orn, symmetric_object: false}
      right: {object_ref: robot, attached_obj: frying_pan, mp_end_step: 1037, subtask_term_step: 1906, retract_type: retract_to_canonical_pose_maintain_orn, symmetric_object: false}
