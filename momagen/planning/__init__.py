"""Robot models and planners that never see the simulator: pinocchio kinematics and IK, the
python-fcl planning world, OMPL base and joint planners and the time laws of joint motion."""
