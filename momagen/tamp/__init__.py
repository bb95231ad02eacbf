"""Task and motion planning for demo generation: samplers, the search tree, motion planning.

Names are re-exported with redundant aliases (``X as X``), so this stays a plain list of imports."""

from momagen.tamp.contact import EXECUTION_FAILURE as EXECUTION_FAILURE
from momagen.tamp.contact import HELD_OBJECT_LOST as HELD_OBJECT_LOST
from momagen.tamp.contact import ContactOptions as ContactOptions
from momagen.tamp.contact import ContactResult as ContactResult
from momagen.tamp.contact import ContactTracker as ContactTracker
from momagen.tamp.contact import RetractResult as RetractResult
from momagen.tamp.contact import held_gripper_commands as held_gripper_commands
from momagen.tamp.contact import held_objects_ok as held_objects_ok
from momagen.tamp.contact import q_from_action as q_from_action
from momagen.tamp.contact import retract as retract
from momagen.tamp.contact import retract_paths as retract_paths
from momagen.tamp.contact import track_contact as track_contact
from momagen.tamp.samplers import BaseCandidate as BaseCandidate
from momagen.tamp.samplers import GateResult as GateResult
from momagen.tamp.samplers import ReachModel as ReachModel
from momagen.tamp.samplers import Rejection as Rejection
from momagen.tamp.samplers import ScoreWeights as ScoreWeights
from momagen.tamp.samplers import arm_ik_candidates as arm_ik_candidates
from momagen.tamp.samplers import base_pose_candidates as base_pose_candidates
from momagen.tamp.samplers import gate as gate
from momagen.tamp.samplers import torso_candidates as torso_candidates
from momagen.tamp.source import ArmSegment as ArmSegment
from momagen.tamp.source import PhaseSegments as PhaseSegments
from momagen.tamp.source import effective_reference as effective_reference
from momagen.tamp.source import pregrasp_world as pregrasp_world
from momagen.tamp.source import reference_pose as reference_pose
from momagen.tamp.source import segment_source as segment_source
from momagen.tamp.source import subsample_contact as subsample_contact
from momagen.tamp.source import subsample_indices as subsample_indices
from momagen.tamp.source import transform_segment as transform_segment
from momagen.tamp.visibility import GazeConfig as GazeConfig
from momagen.tamp.visibility import gaze_angles as gaze_angles
from momagen.tamp.visibility import gaze_torso_path as gaze_torso_path
from momagen.tamp.visibility import in_frustum as in_frustum
from momagen.tamp.visibility import navigation_visibility as navigation_visibility
from momagen.tamp.visibility import navigation_visibility_raycast as navigation_visibility_raycast
from momagen.tamp.visibility import object_surface_points as object_surface_points
from momagen.tamp.visibility import segmentation_visible as segmentation_visible
from momagen.tamp.visibility import visible_fraction as visible_fraction
