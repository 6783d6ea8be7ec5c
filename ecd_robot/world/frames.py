"""The one transform between Meta-World coordinates and the UR5e base frame.

Meta-World's Sawyer reaches along +y with objects at y 0.6-0.9 and x within +-0.15. Turning that
region 90 degrees about z lays its long side along the UR5e's long workspace side (base x) and
puts it inside the box the IK reaches with the tool down (`world.workspace`):
p_base = R p_mw + t with R = Rz(+90 deg), t = (0.55, 0.46, 0), so MW y 0.5..0.95 -> base x
0.05..-0.40 and MW x -0.15..0.15 -> base y 0.31..0.61. Both tables are at z = 0.
"""

from __future__ import annotations

import numpy as np

# A Meta-World action moves the hand clip(a[:3], -1, 1) times this per step (its mocap scale):
# what every policy trained there assumes, unless its checkpoint says otherwise.
METAWORLD_ACTION_SCALE_M = 0.01

R_BASE_MW = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
T_BASE_MW_TRANSLATION = np.array([0.55, 0.46, 0.0])


def t_base_mw() -> np.ndarray:
    """4x4 transform taking Meta-World coordinates to UR5e base coordinates."""
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = R_BASE_MW, T_BASE_MW_TRANSLATION
    return t


def mw_to_base(p_mw: np.ndarray) -> np.ndarray:
    return np.asarray(p_mw, float) @ R_BASE_MW.T + T_BASE_MW_TRANSLATION


def base_to_mw(p_base: np.ndarray) -> np.ndarray:
    return (np.asarray(p_base, float) - T_BASE_MW_TRANSLATION) @ R_BASE_MW


def hand_point_mw(tcp_base: np.ndarray, above_tcp: float = 0.0) -> np.ndarray:
    """Meta-World's hand position for our TCP (base frame, tool pointing down): the point on our
    gripper that stands for the Sawyer's hand, `above_tcp` metres above the TCP."""
    return base_to_mw(tcp_base) + np.array([0.0, 0.0, above_tcp])


def vector_mw_to_base(v_mw: np.ndarray) -> np.ndarray:
    """A displacement (no translation), e.g. a policy's position delta."""
    return np.asarray(v_mw, float) @ R_BASE_MW.T
