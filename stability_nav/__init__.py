"""stability-nav: stability-aware navigation for wheeled off-road robots.

Implements "Learning to Predict Mobile Robot Stability in Off-Road Environments": the camera-based C3
stability label, an IMUNet-style estimator that predicts it from IMU + body velocity, and a simulated
Scout 2.0-like robot in MuJoCo to produce field-trial recordings as ROS 2 bags.

Subpackages: ``stability_nav.envs`` (MuJoCo world), ``stability_nav.estimator`` (C3 labels, windows, model),
``stability_nav.planners`` (cost maps, OMPL), ``stability_nav.io`` (recordings).
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
