"""Planning with the stability estimator: cost maps and OMPL layers."""
