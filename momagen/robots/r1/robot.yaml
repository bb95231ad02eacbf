# Robot spec of the Galaxea-R1-class bimanual mobile manipulator shipped with momagen.
# Everything outside this folder reads the robot through this file (see momagen/robot.py for
# the meaning of every field). Lengths in metres, angles in radians unless a name says _deg.
name: r1
urdf: r1.urdf

joint_groups:
  base: [base_x_joint, base_y_joint, base_yaw_joint]
  torso: [torso_joint1, torso_joint2, torso_joint3, torso_joint4]
  left_arm: [left_arm_joint1, left_arm_joint2, left_arm_joint3, left_arm_joint4, left_arm_joint5, left_arm_joint6]
  left_gripper: [left_gripper_finger_joint1, left_gripper_finger_joint2]
  right_arm: [right_arm_joint1, right_arm_joint2, right_arm_joint3, right_arm_joint4, right_arm_joint5, right_arm_joint6]
  right_gripper: [right_gripper_finger_joint1, right_gripper_finger_joint2]

# The link the base joints move; its origin is on the floor at the footprint centre.
base_link: base_link
# Radius of a circle around the base origin that holds the base body (for cheap footprint tests).
base_footprint_radius: 0.38

arms:
  left:
    joints: left_arm
    gripper: left_gripper
    eef_frame: left_eef_link
    palm_link: left_gripper_link
    finger_links: [left_gripper_finger_link1, left_gripper_finger_link2]
    camera: left_wrist
  right:
    joints: right_arm
    gripper: right_gripper
    eef_frame: right_eef_link
    palm_link: right_gripper_link
    finger_links: [right_gripper_finger_link1, right_gripper_finger_link2]
    camera: right_wrist

# Per finger joint position when open and closed; the jaw width is the sum of the two fingers.
gripper:
  open: 0.05
  closed: 0.0
  max_force: 60.0

# Camera frames use the body convention: +x looks forward, +y left, +z up.
cameras:
  eyes: {frame: eyes_camera_link, width: 256, height: 256, fov_y_deg: 70.0, near: 0.05, far: 10.0}
  left_wrist: {frame: left_wrist_camera_link, width: 256, height: 256, fov_y_deg: 80.0, near: 0.02, far: 3.0}
  right_wrist: {frame: right_wrist_camera_link, width: 256, height: 256, fov_y_deg: 80.0, near: 0.02, far: 3.0}
head_camera: eyes
# The torso link that carries the eyes camera; the look-at solve moves the torso to aim it.
head_link: torso_link4

keyframes:
  # Compact pose for driving: torso crouched, upper arms down, forearms folded up.
  canonical:
    torso: [0.6, -1.2, 0.6, 0.0]
    left_arm: [1.45, 0.0, -2.3, 0.0, 0.85, 0.0]
    right_arm: [1.45, 0.0, -2.3, 0.0, 0.85, 0.0]
  # Ready to manipulate: hands in front of the chest.
  untucked:
    torso: [0.4, -0.8, 0.4, 0.0]
    left_arm: [0.6, 0.0, -1.2, 0.0, 0.6, 0.0]
    right_arm: [0.6, 0.0, -1.2, 0.0, 0.6, 0.0]

# Where the arms work best, as a heading range about the base's forward (+x) axis.
arm_workspace_heading_deg: [-45.0, 45.0]

# The 21-D action: absolute targets (base x, y, yaw in the world frame; joint positions;
# gripper command in [-1, 1], -1 open and +1 closed).
action_layout:
  - [base, 3]
  - [torso, 4]
  - [left_arm, 6]
  - [left_gripper, 1]
  - [right_arm, 6]
  - [right_gripper, 1]

# Link pairs that never need a collision test beyond those joined by a joint (adjacent links
# are always skipped): they touch by design or cannot reach each other.
collision_ignore:
  - [left_gripper_finger_link1, left_gripper_finger_link2]
  - [right_gripper_finger_link1, right_gripper_finger_link2]
  - [base_link, torso_link2]
  - [torso_link1, torso_link3]
  - [torso_link2, torso_link4]
  - [left_arm_link1, left_arm_link3]
  - [right_arm_link1, right_arm_link3]
  - [left_arm_link3, left_arm_link5]
  - [right_arm_link3, right_arm_link5]
  - [left_arm_link3, left_gripper_link]
  - [right_arm_link3, right_gripper_link]
