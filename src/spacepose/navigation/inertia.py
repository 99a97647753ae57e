"""The target's inertia up to scale as five filter states: two log-ratios and the principal axes.

Torque-free rotation (and the gravity-gradient torque's angular acceleration) depends on the
inertia tensor only up to a scale factor, so the filter estimates its shape: 5 parameters.

Parametrization (positive definite and the triangle inequality true by construction). The
principal moments are written through the second moments of the mass distribution
``s_i = int x_i^2 dm > 0`` about the principal axes: ``J_p = (s2 + s3, s1 + s3, s1 + s2)``, so
``J_i > 0`` and ``J_i + J_j >= J_k`` for every choice of ``s > 0`` (a rigid body's moments satisfy
exactly these; Landau & Lifshitz, Mechanics, section 32). Scale fixed by ``s3 = 1``;
the states are ``l = (ln s1, ln s2)``. The principal axes are a rotation ``R_t_p`` (principal ->
target axes) carried as a reference quaternion ``q_t_p`` with a left (target-frame) error
rotation ``R_t_p = exp([theta x]) R_t_p,ref`` folded in and reset like the MEKF attitude.

Error-state block: ``[dl1, dl2, theta_1, theta_2, theta_3]`` (dimensionless, rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, as_array
from ..rotations import dcm_from_quat, quat_from_dcm, quat_from_rotvec, quat_multiply, skew
from ..validation import check_inertia_tensor

N_INERTIA = 5

__all__ = [
    "N_INERTIA",
    "InertiaPrior",
    "apply_inertia_error",
    "inertia_partials",
    "inertia_tensor",
    "moment_ratios",
    "params_from_inertia",
    "principal_moments",
]


def principal_moments(l) -> np.ndarray:
    """Principal moments (3,) up to scale from the log second moments ``l = (ln s1, ln s2)``."""
    s1, s2 = np.exp(np.asarray(l, dtype=float))
    return np.array([s2 + 1.0, s1 + 1.0, s1 + s2])


def inertia_tensor(l, q_t_p) -> np.ndarray:
    """Inertia tensor (3, 3) in target axes, ``R_t_p diag(J_p) R_t_p^T`` (scale: s3 = 1)."""
    R = dcm_from_quat(q_t_p)
    return (R * principal_moments(l)) @ R.T


def inertia_partials(l, q_t_p) -> np.ndarray:
    """dJ/dp (5, 3, 3) at the reference: p = (dl1, dl2, theta) with the left axis error."""
    R = dcm_from_quat(q_t_p)
    s1, s2 = np.exp(np.asarray(l, dtype=float))
    J = (R * principal_moments(l)) @ R.T
    out = np.empty((N_INERTIA, 3, 3))
    out[0] = (R * (s1 * np.array([0.0, 1.0, 1.0]))) @ R.T
    out[1] = (R * (s2 * np.array([1.0, 0.0, 1.0]))) @ R.T
    for i in range(3):
        E = skew(np.eye(3)[i])
        out[2 + i] = E @ J - J @ E
    return out


#: bound on l = ln(s1, s2) (second moments over s3): no body is thinner than a rod of aspect
#: ratio 10 in each direction (s_i / s3 in [1e-2, 1e2]). An EKF that must reorder the moments
#: (a prior whose major axis is the truth's minor one) can run through the sphere into a
#: "rod" with s1, s2 -> 0 (measured: moment ratios of 4400 on a random tumble, the rate's
#: dynamics then singular); the bound keeps the state physical, it does not fix the estimate.
L_BOUND = float(np.log(100.0))


def apply_inertia_error(l, q_t_p, x) -> tuple[np.ndarray, np.ndarray]:
    """Fold an error ``x`` (5,) into the reference (the reset after an update); l is kept
    within +-L_BOUND."""
    x = np.asarray(x, dtype=float)
    q = quat_multiply(quat_from_rotvec(x[2:5]), q_t_p)
    l_new = np.clip(np.asarray(l, dtype=float) + x[:2], -L_BOUND, L_BOUND)
    return l_new, q / np.linalg.norm(q)


def params_from_inertia(inertia) -> tuple[np.ndarray, np.ndarray]:
    """``(l, q_t_p)`` of an inertia tensor (3, 3) or 3 principal moments (any scale).

    Principal axes sorted by increasing moment (axis 3 = major), right-handed. Raises
    InputError unless the tensor is symmetric positive definite with ``J_i + J_j > J_k``.
    """
    J = np.asarray(inertia, dtype=float)
    if J.shape == (3,):
        J = np.diag(J)
    J = check_inertia_tensor(as_array(J, (3, 3), "inertia"), "inertia")
    w, V = np.linalg.eigh(0.5 * (J + J.T))
    s = 0.5 * w.sum() - w  # second moments (s1, s2, s3)
    if np.any(s <= 1e-9 * w.max()):
        raise InputError(f"inertia is a flat plate or a line (principal moments {w.tolist()})")
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    # J_p = (s2 + s3, s1 + s3, s1 + s2): principal axis k carries moment w_k
    l = np.log(s[:2] / s[2])
    return l, quat_from_dcm(V)


def moment_ratios(l) -> tuple[np.ndarray, np.ndarray]:
    """((J1/J3, J2/J3) (2,), their Jacobian d ratios / dl (2, 2))."""
    s1, s2 = np.exp(np.asarray(l, dtype=float))
    J1, J2, J3 = s2 + 1.0, s1 + 1.0, s1 + s2
    r = np.array([J1 / J3, J2 / J3])
    # dJ/dl1 = s1 (0, 1, 1), dJ/dl2 = s2 (1, 0, 1)
    D = np.array(
        [
            [-J1 * s1 / J3**2, (s2 * J3 - J1 * s2) / J3**2],
            [(s1 * J3 - J2 * s1) / J3**2, -J2 * s2 / J3**2],
        ]
    )
    return r, D


@dataclass(frozen=True)
class InertiaPrior:
    """The filter's a-priori inertia: a tensor (3, 3) in target axes (any scale) or 3 principal
    moments, with 1-sigma on each moment ratio (relative, default 30 %) and on the orientation
    of the principal axes (rad, default 10 deg). ``source`` says where it came from."""

    inertia: tuple
    ratio_sigma: float = 0.3
    axes_sigma_rad: float = float(np.deg2rad(10.0))
    source: str = "user"

    def __post_init__(self):
        if not (np.isfinite(self.ratio_sigma) and self.ratio_sigma > 0):
            raise InputError(f"inertia ratio sigma must be finite and > 0, got {self.ratio_sigma}")
        if not (np.isfinite(self.axes_sigma_rad) and self.axes_sigma_rad > 0):
            raise InputError(
                f"inertia axes sigma must be finite and > 0, got {self.axes_sigma_rad}"
            )
        params_from_inertia(self.inertia)  # validates

    def mean_and_covariance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(l (2,), q_t_p (4,), P (5, 5)): the ratio sigma is on ln(J1/J3) and ln(J2/J3),
        independent, mapped to l through the inverse Jacobian of the log-ratios."""
        l, q = params_from_inertia(self.inertia)
        r, D = moment_ratios(l)
        G = D / r[:, None]  # d ln(r) / dl
        Ginv = np.linalg.pinv(G, rcond=1e-6)  # singular only for a flat plate (J3 = J1 + J2)
        P = np.zeros((N_INERTIA, N_INERTIA))
        P[:2, :2] = Ginv @ (np.eye(2) * np.log1p(self.ratio_sigma) ** 2) @ Ginv.T
        P[2:, 2:] = np.eye(3) * self.axes_sigma_rad**2
        return l, q, P
