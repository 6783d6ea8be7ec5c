"""Camera model, ArUco marker detection and pose, and the 12-D observation from what is seen."""
