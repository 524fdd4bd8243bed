"""ROS 2 runtime: simulator and controller processes, recorder, launcher."""
