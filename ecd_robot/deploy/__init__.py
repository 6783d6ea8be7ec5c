"""Running policies on the UR5e: policy adapters, the closed loop, the simulated and the real
deployment, Table IV."""
