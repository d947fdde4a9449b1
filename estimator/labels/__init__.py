"""The ground-truth pipeline: ArUco marker tracking, C3 labels, windows, velocity, outliers, dataset, Table I."""
