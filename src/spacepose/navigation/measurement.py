"""Line-normal pseudo-measurement model (Sharma & D'Amico Eq. 24, 28-29) and its Jacobians.

Modelled normal of model segment (B1, B2) (target frame): P_j = R_c_t B_j + t_c, c = P1 x P2,
N = c/|c|. With Pi = (I - N N^T)/|c|: dN/dP1 = -Pi [P2 x], dN/dP2 = Pi [P1 x] (the one copy,
`lines.cross_normal`, shared with the measured normals' noise).
The measured side (Eq. 25-27) lives in `spacepose.lines`.
"""

from __future__ import annotations

import numpy as np

from ..lines import LineMeasurements, cross_normal, line_normals_from_pixels

__all__ = ["LineMeasurements", "line_normals_from_pixels", "predict_normals"]


def predict_normals(R_c_t: np.ndarray, t_c: np.ndarray, p1_t: np.ndarray, p2_t: np.ndarray):
    """Modelled normals N (K,3) (Eq. 24), dN/dP1 and dN/dP2 (K,3,3), camera points P1, P2 and
    the sine of the angle between P1 and P2 (a degeneracy measure)."""
    P1 = p1_t @ R_c_t.T + t_c
    P2 = p2_t @ R_c_t.T + t_c
    N, dN_dP1, dN_dP2, cn = cross_normal(P1, P2, tiny=0.0)
    sin_angle = cn / np.maximum(np.linalg.norm(P1, axis=1) * np.linalg.norm(P2, axis=1), 1e-300)
    return N, dN_dP1, dN_dP2, P1, P2, sin_angle
