"""UR5e task scenes in simulation: Meta-World objects in the robot frame, markers, camera."""
