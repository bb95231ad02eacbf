"""Empty by design: dataset exports for training pipelines (robomimic-ready ``next_obs`` and
``mask/``, LeRobot v3) come here (issue 17)."""
