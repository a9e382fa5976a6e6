"""Training: the loop, run directories and checkpoints, the data pipeline, plots."""
