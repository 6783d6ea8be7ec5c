"""The box the TCP works in, in the UR base frame: what the safety layer clips targets to, what
the task regions are laid into (`world.frames`), what a plausible detection lies near."""

# Reachable with the tool pointing down (checked by the IK tests), in the UR base frame.
# z low: the TCP is 40 mm above the fingertips, so they stay >= 10 mm above the table (and
# Meta-World's hand floor is 0.05 too).
WORKSPACE_LOW = (-0.40, 0.30, 0.05)
WORKSPACE_HIGH = (0.15, 0.62, 0.40)
