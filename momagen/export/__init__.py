"""Dataset exports for training pipelines: robomimic-complete HDF5 (``next_obs``, ``dones``,
``rewards``, ``mask/train`` and ``mask/valid``) and the LeRobotDataset v3.0 layout
(``python -m momagen.export``)."""

from momagen.export.lerobot import LeRobotSummary, export_lerobot
from momagen.export.robomimic import RobomimicSummary, complete_for_robomimic, split_demos

__all__ = ["LeRobotSummary", "RobomimicSummary", "complete_for_robomimic", "export_lerobot", "split_demos"]
