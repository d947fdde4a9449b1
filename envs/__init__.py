"""MuJoCo world of stability-nav: the Scout 2.0-like robot, terrain heightfields, sensors, field trials."""
