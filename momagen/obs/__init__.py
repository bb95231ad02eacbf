"""Observations rendered from recorded states: RGB-D and segmentation images of the robot's cameras
(:mod:`~momagen.obs.render`), fused point clouds (:mod:`~momagen.obs.pointcloud`) and whole datasets
(:mod:`~momagen.obs.dataset`, ``python -m momagen.render_obs``; :func:`render_group` for one demo,
which ``python -m momagen.search --obs`` calls)."""

from momagen.obs.dataset import CAMERAS, MODALITIES, RenderSettings, render_dataset, render_group
from momagen.obs.pointcloud import VOXEL_M, PointCloud, backproject, fuse, voxel_representatives
from momagen.obs.render import RecordedStates, StateRenderer, check_cameras, group_states, read_states

__all__ = ["CAMERAS", "MODALITIES", "VOXEL_M", "PointCloud", "RecordedStates", "RenderSettings", "StateRenderer",
           "backproject", "check_cameras", "fuse", "group_states", "read_states", "render_dataset", "render_group",
           "voxel_representatives"]
