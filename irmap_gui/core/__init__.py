"""The method of the paper, Qt-free: sensor description, NN range corrector and
its training, the probabilistic sensor model, the occupancy grid and mapper,
calibration statistics and map evaluation."""
