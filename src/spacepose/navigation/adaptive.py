"""Adaptive process noise: the filter's two noise densities scaled by factors learnt on line.

Why: a torque-free model of a target whose inertia is being learnt (or a constant-rate model of
a tumbling one) and a Keplerian model of a relative orbit perturbed by differential drag and SRP
are wrong by amounts nobody knows in advance. A fixed process noise then either lies (errors
outside the 3-sigma bounds) or wastes accuracy. Here the translational and the rotational
densities are ``lambda_j`` times their nominal values, and ``theta_j = ln lambda_j`` is
estimated from the innovations by recursive maximum likelihood (Mehra 1970, "On the
identification of variances and adaptive Kalman filtering", IEEE TAC 15(2); in its recursive,
forgetting-factor form as in Ljung & Soderstrom 1983, "Theory and Practice of Recursive
Identification", ch. 3): the innovation-based branch of adaptive Kalman filtering (Mohamed &
Schwarz 1999, J. Geodesy 73). In this field: Aghili & Parsa 2007 (IEEE/RSJ IROS, a
noise-adaptive Kalman filter for a tumbling satellite that also estimates its inertia
parameters) and Stacey & D'Amico 2021 (IEEE TAES, adaptive, dynamically constrained process
noise for orbit determination). Here only two scale factors are learnt, so the structure of Q
(its continuous-time model) is kept, as Stacey & D'Amico argue it should be.

For each scalar innovation nu with variance S the log-likelihood is -(ln S + nu^2/S)/2 and
    d/dtheta_j = (nu^2/S - 1) s_j lambda_j / (2 S),   s_j = dS/dlambda_j = h dP_j h^T,
with the sensitivities dP_j = dP/dlambda_j propagated alongside P exactly for the linearised
filter: dP_j <- Phi dP_j Phi^T + Q_j at each prediction and dP_j <- A dP_j A^T, A = I - K h,
at each scalar update (the Joseph form's derivative at the optimal gain). The Fisher
information s_j s_k lambda_j lambda_k / (2 S^2) is accumulated with exponential forgetting
(memory ``adapt_time_s``) and each update takes one Fisher-scoring step, clipped and bounded to
[adapt_min, adapt_max]. The innovations are those of the first (prior-linearised) pass, also
when the update then iterates: a filter whose errors are large for its covariance iterates at
every update, and is the one whose noise must grow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_SOURCES = 2  # translational, rotational
SOURCES = ("translational", "rotational")
_PRIOR_INFO = 2.0  # information on theta never below this (a step of at most ~1/2 per unit score)
_MAX_STEP = 0.25  # ln-scale change per update at most
_MAX_SCORE = 9.0  # robust cap on nu^2/S - 1 (one outlier cannot blow the scale up)

__all__ = [
    "AdaptiveNoise",
    "SOURCES",
    "adapt_after_update",
    "new_adaptive_noise",
    "propagate_sensitivities",
]


@dataclass(frozen=True)
class AdaptiveNoise:
    """log_scale (2,): ln lambda of [translational, rotational]; info (2, 2): accumulated Fisher
    information of log_scale; dP (2, n, n): dP/dlambda_j; t (s): time of the last update."""

    log_scale: np.ndarray
    info: np.ndarray
    dP: np.ndarray
    t: float

    @property
    def scale(self) -> np.ndarray:
        return np.exp(self.log_scale)


def new_adaptive_noise(n: int, t: float) -> AdaptiveNoise:
    """Nominal noise (lambda = 1), no information yet, zero sensitivities (n error states)."""
    return AdaptiveNoise(np.zeros(N_SOURCES), np.zeros((2, 2)), np.zeros((2, n, n)), float(t))


def propagate_sensitivities(adapt: AdaptiveNoise, Phi: np.ndarray, Q_units) -> AdaptiveNoise:
    """dP_j <- Phi dP_j Phi^T + Q_j (Q_units (2, n, n): each source at its nominal density)."""
    dP = np.einsum("ij,sjk,lk->sil", Phi, adapt.dP, Phi) + Q_units
    return AdaptiveNoise(adapt.log_scale, adapt.info, dP, adapt.t)


def adapt_after_update(adapt: AdaptiveNoise, records, t: float, config, use_score: bool):
    """Carry the sensitivities through the scalar updates ``records`` [(h, K, S, nu), ...] (in
    the order applied) and, when ``use_score``, take one Fisher-scoring step on log_scale."""
    dP = adapt.dP.copy()
    lam = adapt.scale
    g = np.zeros(N_SOURCES)
    info = np.zeros((N_SOURCES, N_SOURCES))
    for h, K, S, nu in records:
        u = dP @ h  # (2, n)
        s = u @ h  # (2,) dS/dlambda_j
        if use_score:
            d = s * lam / S
            g += 0.5 * min(nu * nu / S - 1.0, _MAX_SCORE) * d
            info += 0.5 * np.outer(d, d)
        # A dP A^T = dP - K u^T - u K^T + (h.u) K K^T with A = I - K h^T (a rank-2 update)
        dP -= np.einsum("i,sj->sij", K, u) + np.einsum("si,j->sij", u, K)
        dP += s[:, None, None] * np.outer(K, K)[None]
    dP = 0.5 * (dP + np.swapaxes(dP, 1, 2))
    if not use_score or not records:
        return AdaptiveNoise(adapt.log_scale, adapt.info, dP, adapt.t)
    rho = float(np.exp(-max(t - adapt.t, 0.0) / config.adapt_time_s))
    acc = rho * adapt.info + info
    step = np.linalg.solve(acc + _PRIOR_INFO * np.eye(N_SOURCES), g)
    step = np.clip(step, -_MAX_STEP, _MAX_STEP)
    lo, hi = np.log(config.adapt_min), np.log(config.adapt_max)
    log_scale = np.clip(adapt.log_scale + step, lo, hi)
    return AdaptiveNoise(log_scale, acc, dP, float(t))
