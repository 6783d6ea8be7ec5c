"""UR5e model, kinematics, IK, trajectories, safety layer and the control stack."""
