"""Empty by design: observation rendering from recorded states (RGB-D, segmentation, fused point
clouds from the eyes and wrist cameras) comes here (issue 17)."""
