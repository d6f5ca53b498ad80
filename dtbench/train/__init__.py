"""Training: configs, launch files, the loop, run directories."""
