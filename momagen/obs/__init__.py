"""Observations rendered from recorded states: RGB-D and segmentation images of the robot's cameras
(:mod:`~momagen.obs.render`), fused point clouds (:mod:`~momagen.obs.pointcloud`) and whole datasets
(:mod:`~momagen.obs.dataset`, ``python -m momagen.render_obs``)."""

from momagen.obs.dataset import RenderSettings, render_dataset
from momagen.obs.pointcloud import PointCloud, backproject, fuse
from momagen.obs.render import RecordedStates, StateRenderer, read_states

__all__ = ["PointCloud", "RecordedStates", "RenderSettings", "StateRenderer", "backproject", "fuse", "read_states",
           "render_dataset"]
