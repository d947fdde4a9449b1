"""Reading and writing recordings: ROS 1/2 bags, videos, CSV logs, trial metadata."""
