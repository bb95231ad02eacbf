"""Files in and out: demos and datasets in robomimic's HDF5 layout (read, write, replay), rerun
recordings and videos."""
