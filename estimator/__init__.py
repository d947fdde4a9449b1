"""The stability estimator: C3 labels, dataframes, IMUNet models, training, runtime and shipped weights."""
