"""The UR5e model: its description (MJCF, URDF), kinematics and trajectories."""
