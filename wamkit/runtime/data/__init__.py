"""Data: LeRobot datasets in, the embedded Meta-World demo, windows, normalisation."""
