"""Absolute and relative orbit mechanics: Keplerian elements, RTN frame, quasi-nonsingular ROE.

Conventions (docs/conventions.md): SI units (m, s, rad); chief = servicer, deputy = target;
``rho = R_rtn_i (r_deputy - r_chief)`` in RTN (R radial out, T = N x R, N along r x v);
``rho_dot`` is the derivative seen in the rotating RTN frame. ROE are dimensionless, ordered
``[da, dlambda, dex, dey, dix, diy]`` (D'Amico 2005/2010 quasi-nonsingular set).

Sources:
- [SD] Sharma & D'Amico, "Reduced-dynamics pose estimation for non-cooperative spacecraft
  rendezvous using monocular vision", Eq. 7 (Keplerian ROE STM), Appendix A (ROE -> RTN).
- [KGD] Koenig, Guffanti & D'Amico, "New State Transition Matrices for Spacecraft Relative
  Motion in Perturbed Orbits", JGCD 40(7), 2017, Eqs. 14-16 and A6 (J2 STM, qns ROE).
- [V] Vallado, "Fundamentals of Astrodynamics and Applications", 4th ed., Algs. 2 (Kepler),
  9-10 (rv2coe/coe2rv), Eq. 9-41 (secular J2 rates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spacepose.errors import InputError, as_array

MU_EARTH = 3.986004418e14
"""Earth gravitational parameter GM [m^3/s^2] (WGS-84 / IERS 2010 value, incl. atmosphere)."""

R_EARTH = 6378136.3
"""Earth equatorial radius [m] of the EGM-96 / GGM gravity models (normalises J2)."""

R_EARTH_WGS84 = 6378137.0
"""Earth equatorial radius [m] of the WGS-84 ellipsoid (the rendered Earth's sphere)."""

GMST_J2000_DEG = 280.46061837
"""Greenwich mean sidereal angle at J2000.0 (2000-01-01 12:00 UT1) [deg] (IAU 1982, linear)."""

GMST_RATE_DEG_PER_DAY = 360.98564736629
"""Rate of the Greenwich mean sidereal angle [deg per solar day] (IAU 1982, linear)."""

JD_UNIX_EPOCH = 2440587.5
"""Julian date of 1970-01-01 00:00 UTC."""

JD_J2000 = 2451545.0
"""Julian date of J2000.0."""

J2 = 1.08262668e-3
"""Earth's unnormalised second zonal harmonic, EGM-96: J2 = -sqrt(5) C20_bar = 1.0826267e-3."""

TWO_PI = 2.0 * math.pi
_SIN_I_MIN = 1e-8


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------
def wrap_angle(x):
    """Wrap angle(s) to (-pi, pi]; a float in, a float out; arrays keep their shape."""
    arr = np.asarray(x, dtype=float)
    y = np.mod(arr + math.pi, TWO_PI) - math.pi  # [-pi, pi)
    y = np.where(y <= -math.pi, y + TWO_PI, y)
    return float(y) if y.ndim == 0 else y


def _wrap_2pi(x: float) -> float:
    """Wrap a scalar angle to [0, 2 pi)."""
    y = math.fmod(x, TWO_PI)
    if y < 0.0:
        y += TWO_PI
    return 0.0 if y >= TWO_PI else y


def _check_mu(mu) -> float:
    mu = float(as_array(mu, (), "mu"))
    if mu <= 0.0:
        raise InputError(f"mu must be > 0, got {mu}")
    return mu


def _check_scalar(value, name: str) -> float:
    return float(as_array(value, (), name))


def _check_elements(value, name: str) -> KeplerianElements:
    if not isinstance(value, KeplerianElements):
        raise InputError(f"{name} must be a KeplerianElements, got {type(value).__name__}")
    return value


def solve_kepler(M, e, tol: float = 1e-14, max_iter: int = 50):
    """Eccentric anomaly E solving Kepler's equation M = E - e sin E (elliptic, 0 <= e < 1).

    Vectorised Newton iteration on the mean anomaly wrapped to (-pi, pi] with Danby's starting
    guess E0 = M + 0.85 e sign(sin M) ([V] Alg. 2; Danby 1987), which converges for every e < 1.
    The returned E is continuous with the input M (E - M is wrapped back on). Scalars in give a
    float out; arrays broadcast.
    """
    if isinstance(M, float | int) and isinstance(e, float | int):
        return _solve_kepler_scalar(float(M), float(e), tol, max_iter)
    M_arr = np.asarray(M, dtype=float)
    e_arr = np.asarray(e, dtype=float)
    if not np.all(np.isfinite(M_arr)):
        raise InputError("M (mean anomaly) contains non-finite values (NaN or inf)")
    if not np.all(np.isfinite(e_arr)) or np.any(e_arr < 0.0) or np.any(e_arr >= 1.0):
        raise InputError(f"e (eccentricity) must be finite and in [0, 1), got {e!r}")
    M_arr, e_arr = np.broadcast_arrays(M_arr, e_arr)
    Mw = np.asarray(wrap_angle(M_arr), dtype=float)
    sign = np.where(np.sin(Mw) >= 0.0, 1.0, -1.0)
    E = Mw + 0.85 * e_arr * sign
    for _ in range(max_iter):
        f = E - e_arr * np.sin(E) - Mw
        fp = 1.0 - e_arr * np.cos(E)
        dE = f / fp
        E = E - dE
        if np.all(np.abs(dE) <= tol * (1.0 + np.abs(E))):
            break
    else:  # pragma: no cover - Newton from Danby's guess converges in < 10 steps for e < 1
        resid = np.max(np.abs(E - e_arr * np.sin(E) - Mw))
        if resid > 1e-10:
            raise InputError(f"solve_kepler did not converge (residual {resid:.3e} rad)")
    E = E + (M_arr - Mw)
    return float(E) if E.ndim == 0 else E


def _solve_kepler_scalar(M: float, e: float, tol: float, max_iter: int) -> float:
    """Scalar twin of `solve_kepler` in plain floats (hot path of the filter)."""
    if not (math.isfinite(M) and math.isfinite(e)) or not 0.0 <= e < 1.0:
        raise InputError(f"solve_kepler needs finite M and e in [0, 1), got M={M!r}, e={e!r}")
    Mw = float(wrap_angle(M))
    E = Mw + 0.85 * e * (1.0 if math.sin(Mw) >= 0.0 else -1.0)
    for _ in range(max_iter):
        dE = (E - e * math.sin(E) - Mw) / (1.0 - e * math.cos(E))
        E -= dE
        if abs(dE) <= tol * (1.0 + abs(E)):
            break
    return E + (M - Mw)


def _true_from_eccentric(E, e):
    return 2.0 * np.arctan2(np.sqrt(1.0 + e) * np.sin(E / 2.0), np.sqrt(1.0 - e) * np.cos(E / 2.0))


def _mean_from_true(f: float, e: float) -> float:
    E = 2.0 * math.atan2(
        math.sqrt(1.0 - e) * math.sin(f / 2.0), math.sqrt(1.0 + e) * math.cos(f / 2.0)
    )
    return E - e * math.sin(E)


# --------------------------------------------------------------------------------------------
# Keplerian elements
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KeplerianElements:
    """Classical osculating (or mean) Keplerian elements, SI units and radians.

    ``a`` semi-major axis [m] (> 0), ``e`` eccentricity in [0, 1), ``i`` inclination, ``raan``
    right ascension of the ascending node, ``argp`` argument of perigee, ``mean_anomaly``.
    Angles are stored as given (not wrapped). Properties that need GM use ``MU_EARTH``.
    """

    a: float
    e: float
    i: float
    raan: float
    argp: float
    mean_anomaly: float

    def __post_init__(self) -> None:
        for name in ("a", "e", "i", "raan", "argp", "mean_anomaly"):
            value = getattr(self, name)
            try:
                fval = float(value)
            except (TypeError, ValueError) as exc:
                raise InputError(
                    f"KeplerianElements.{name} must be a number, got {value!r}"
                ) from exc
            if not math.isfinite(fval):
                raise InputError(f"KeplerianElements.{name} must be finite, got {fval}")
            object.__setattr__(self, name, fval)
        if self.a <= 0.0:
            raise InputError(f"KeplerianElements.a (semi-major axis) must be > 0, got {self.a}")
        if not 0.0 <= self.e < 1.0:
            raise InputError(f"KeplerianElements.e (eccentricity) must be in [0, 1), got {self.e}")

    # -- conversions to/from arrays -----------------------------------------------------------
    def to_array(self) -> np.ndarray:
        """``[a, e, i, raan, argp, mean_anomaly]`` as a (6,) array."""
        return np.array([self.a, self.e, self.i, self.raan, self.argp, self.mean_anomaly])

    @classmethod
    def from_array(cls, x) -> KeplerianElements:
        """Inverse of :meth:`to_array`."""
        x = as_array(x, (6,), "elements")
        return cls(*(float(v) for v in x))

    # -- derived quantities -------------------------------------------------------------------
    @property
    def mean_motion(self) -> float:
        """Keplerian mean motion n = sqrt(mu / a^3) [rad/s] (mu = MU_EARTH)."""
        return math.sqrt(MU_EARTH / self.a**3)

    @property
    def period(self) -> float:
        """Orbital period 2 pi / n [s]."""
        return TWO_PI / self.mean_motion

    @property
    def eccentric_anomaly(self) -> float:
        """Eccentric anomaly E [rad] (Kepler's equation)."""
        return solve_kepler(self.mean_anomaly, self.e)

    @property
    def true_anomaly(self) -> float:
        """True anomaly f in (-pi, pi] (consistent with the wrapped mean anomaly)."""
        E = solve_kepler(wrap_angle(self.mean_anomaly), self.e)
        return float(_true_from_eccentric(E, self.e))

    @property
    def argument_of_latitude(self) -> float:
        """True argument of latitude u = argp + f [rad], wrapped to [0, 2 pi)."""
        return _wrap_2pi(self.argp + self.true_anomaly)

    @property
    def radius(self) -> float:
        """Orbital radius r = a (1 - e cos E) [m]."""
        return self.a * (1.0 - self.e * math.cos(self.eccentric_anomaly))

    def replace(self, **changes) -> KeplerianElements:
        """Copy with some fields changed (validated again)."""
        fields = {k: getattr(self, k) for k in ("a", "e", "i", "raan", "argp", "mean_anomaly")}
        unknown = set(changes) - set(fields)
        if unknown:
            raise InputError(f"unknown KeplerianElements field(s): {sorted(unknown)}")
        fields.update(changes)
        return KeplerianElements(**fields)

    # -- propagation / Cartesian --------------------------------------------------------------
    def propagate(self, dt, mu=MU_EARTH) -> KeplerianElements:
        """Two-body propagation by ``dt`` seconds: M <- M + n dt, wrapped to [0, 2 pi)."""
        dt = _check_scalar(dt, "dt")
        n = math.sqrt(_check_mu(mu) / self.a**3)
        return self.replace(mean_anomaly=_wrap_2pi(self.mean_anomaly + n * dt))

    def to_cartesian(self, mu=MU_EARTH) -> tuple[np.ndarray, np.ndarray]:
        """Inertial position (3,) [m] and velocity (3,) [m/s] ([V] Alg. 10, via E)."""
        mu = _check_mu(mu)
        a, e = self.a, self.e
        E = solve_kepler(self.mean_anomaly, e)
        cE, sE = math.cos(E), math.sin(E)
        eta = math.sqrt(1.0 - e * e)
        r = a * (1.0 - e * cE)
        # perifocal frame (P towards perigee, Q = W x P)
        r_pf = np.array([a * (cE - e), a * eta * sE, 0.0])
        v_pf = math.sqrt(mu * a) / r * np.array([-sE, eta * cE, 0.0])
        R = _perifocal_to_inertial(self.raan, self.i, self.argp)
        return R @ r_pf, R @ v_pf

    @classmethod
    def from_cartesian(cls, r, v, mu=MU_EARTH) -> KeplerianElements:
        """Osculating elements of an elliptic inertial state ([V] Alg. 9, singularity-safe).

        Angles come back in [0, 2 pi). Equatorial orbits (i = 0 or pi) get raan = 0; for a
        circular orbit argp is whatever the numerical eccentricity vector gives (argp + M is then
        the well-defined argument of latitude).
        """
        r = as_array(r, (3,), "r")
        v = as_array(v, (3,), "v")
        mu = _check_mu(mu)
        rn = float(np.linalg.norm(r))
        if rn == 0.0:
            raise InputError("r (position) must be non-zero")
        h = np.cross(r, v)
        hn = float(np.linalg.norm(h))
        if hn <= 1e-12 * rn * max(float(np.linalg.norm(v)), 1e-300):
            raise InputError("r and v are parallel (rectilinear orbit): no orbital elements")
        energy = 0.5 * float(v @ v) - mu / rn
        if energy >= 0.0:
            raise InputError(f"(r, v) is not an elliptic orbit (specific energy {energy} >= 0)")
        a = -mu / (2.0 * energy)
        w_hat = h / hn
        i = math.atan2(math.hypot(w_hat[0], w_hat[1]), w_hat[2])
        node = np.array([-h[1], h[0], 0.0])
        node_n = float(np.linalg.norm(node))
        if node_n <= 1e-12 * hn:  # equatorial: measure from the inertial x axis
            raan = 0.0
            n_hat = np.array([1.0, 0.0, 0.0])
        else:
            n_hat = node / node_n
            raan = math.atan2(n_hat[1], n_hat[0])
        m_hat = np.cross(w_hat, n_hat)
        u = math.atan2(float(r @ m_hat), float(r @ n_hat))
        e_vec = ((float(v @ v) - mu / rn) * r - float(r @ v) * v) / mu
        ex, ey = float(e_vec @ n_hat), float(e_vec @ m_hat)
        e = math.hypot(ex, ey)
        if e >= 1.0:
            raise InputError(f"(r, v) eccentricity {e} >= 1")
        argp = math.atan2(ey, ex)
        M = _mean_from_true(u - argp, e)
        return cls(a, e, i, _wrap_2pi(raan), _wrap_2pi(argp), _wrap_2pi(M))


def _perifocal_to_inertial(raan: float, i: float, argp: float) -> np.ndarray:
    """R3(-raan) R1(-i) R3(-argp): perifocal (P, Q, W) components -> inertial."""
    cO, sO = math.cos(raan), math.sin(raan)
    ci, si = math.cos(i), math.sin(i)
    cw, sw = math.cos(argp), math.sin(argp)
    return np.array(
        [
            [cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si],
            [sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si],
            [sw * si, cw * si, ci],
        ]
    )


# --------------------------------------------------------------------------------------------
# RTN frame and Cartesian relative state
# --------------------------------------------------------------------------------------------
def _rtn_and_rate(r, v, r_name: str = "r", v_name: str = "v") -> tuple[np.ndarray, float]:
    r = as_array(r, (3,), r_name)
    v = as_array(v, (3,), v_name)
    rn = float(np.linalg.norm(r))
    if rn == 0.0:
        raise InputError(f"{r_name} (position) must be non-zero")
    h = np.cross(r, v)
    hn = float(np.linalg.norm(h))
    if hn <= 1e-12 * rn * max(float(np.linalg.norm(v)), 1e-300):
        raise InputError(f"{r_name} and {v_name} are parallel: RTN frame undefined")
    R_hat = r / rn
    N_hat = h / hn
    T_hat = np.cross(N_hat, R_hat)
    return np.vstack([R_hat, T_hat, N_hat]), hn / rn**2


def rtn_matrix(r, v) -> np.ndarray:
    """``R_rtn_i`` (3, 3): rows are the R, T, N unit vectors of the state (r, v) in inertial axes.

    Maps inertial components to RTN components: ``x_rtn = rtn_matrix(r, v) @ x_i``.
    """
    return _rtn_and_rate(r, v)[0]


def relative_rtn(
    r_chief, v_chief, r_deputy, v_deputy, a_chief=None
) -> tuple[np.ndarray, np.ndarray]:
    """Deputy state relative to the chief in the chief's RTN frame.

    ``rho = C (r_d - r_c)``, ``rho_dot = C (v_d - v_c) - w x rho`` with ``C = R_rtn_i`` and
    ``w`` the angular velocity of the RTN frame in RTN components, ``w = [r a_N / |h|, 0,
    |h| / r^2]`` (w_T is always 0). Under a central force (two-body) ``a_N = 0`` and ``w =
    (r x v) / r^2`` exactly. ``a_chief`` (3,), the chief's total inertial acceleration, adds the
    radial rate of a perturbed frame (J2 in LEO: ~1e-6 rad/s, i.e. ~1e-5 m/s at 10 m); it is
    neglected when None.
    """
    C, w_n = _rtn_and_rate(r_chief, v_chief, "r_chief", "v_chief")
    r_d = as_array(r_deputy, (3,), "r_deputy")
    v_d = as_array(v_deputy, (3,), "v_deputy")
    r_c = np.asarray(r_chief, dtype=float)
    v_c = np.asarray(v_chief, dtype=float)
    w_r = 0.0
    if a_chief is not None:
        acc_n = float(C[2] @ as_array(a_chief, (3,), "a_chief"))
        w_r = float(np.linalg.norm(r_c)) * acc_n / (w_n * float(r_c @ r_c))  # r a_N / |h|
    rho = C @ (r_d - r_c)
    w = np.array([w_r, 0.0, w_n])
    rho_dot = C @ (v_d - v_c) - np.cross(w, rho)
    return rho, rho_dot


# --------------------------------------------------------------------------------------------
# Quasi-nonsingular relative orbital elements
# --------------------------------------------------------------------------------------------
def roe_from_elements(chief: KeplerianElements, deputy: KeplerianElements) -> np.ndarray:
    """Quasi-nonsingular ROE (6,) of ``deputy`` w.r.t. ``chief`` (D'Amico 2010; [SD] Eq. 5).

    da = (a_d - a_c)/a_c; dlambda = wrap(u_d - u_c + dO cos i_c) with u = M + argp (mean);
    dex, dey = difference of (e cos argp, e sin argp); dix = i_d - i_c; diy = dO sin i_c, where
    dO = wrap(O_d - O_c) is wrapped to (-pi, pi] BEFORE the cos/sin i_c products.
    """
    c = _check_elements(chief, "chief")
    d = _check_elements(deputy, "deputy")
    d_raan = wrap_angle(d.raan - c.raan)
    return np.array(
        [
            (d.a - c.a) / c.a,
            wrap_angle(
                (d.mean_anomaly + d.argp) - (c.mean_anomaly + c.argp) + d_raan * math.cos(c.i)
            ),
            d.e * math.cos(d.argp) - c.e * math.cos(c.argp),
            d.e * math.sin(d.argp) - c.e * math.sin(c.argp),
            d.i - c.i,
            d_raan * math.sin(c.i),
        ]
    )


def _check_sin_i(chief: KeplerianElements) -> float:
    s = math.sin(chief.i)
    if abs(s) < _SIN_I_MIN:
        raise InputError(
            f"chief.i = {chief.i} rad: ROE map singular for equatorial chief (|sin i| < 1e-8)"
        )
    return s


def elements_from_roe(chief: KeplerianElements, roe) -> KeplerianElements:
    """Deputy elements from chief elements and ROE: the exact inverse of `roe_from_elements`.

    a_d = a_c (1 + da); (e cos w, e sin w)_d = (e cos w, e sin w)_c + (dex, dey);
    i_d = i_c + dix; O_d = O_c + diy / sin i_c; M_d = M_c + w_c + dlambda - (O_d - O_c) cos i_c
    - w_d. Angles are returned in [0, 2 pi). Raises InputError for |sin i_c| < 1e-8 or for ROE
    giving a_d <= 0 or e_d >= 1.
    """
    c = _check_elements(chief, "chief")
    roe = as_array(roe, (6,), "roe")
    si = _check_sin_i(c)
    da, dl, dex, dey, dix, diy = roe
    ex = c.e * math.cos(c.argp) + dex
    ey = c.e * math.sin(c.argp) + dey
    e_d = math.hypot(ex, ey)
    argp_d = math.atan2(ey, ex) if e_d > 0.0 else 0.0
    d_raan = diy / si
    M_d = c.mean_anomaly + c.argp + dl - d_raan * math.cos(c.i) - argp_d
    a_d = c.a * (1.0 + da)
    if a_d <= 0.0:
        raise InputError(f"roe[0] (da) = {da} gives a non-positive deputy semi-major axis")
    if e_d >= 1.0:
        raise InputError(f"roe[2:4] (dex, dey) give deputy eccentricity {e_d} >= 1")
    return KeplerianElements(
        a_d, e_d, c.i + dix, _wrap_2pi(c.raan + d_raan), _wrap_2pi(argp_d), _wrap_2pi(M_d)
    )


def roe_to_rtn_matrix(chief: KeplerianElements, mu=MU_EARTH) -> np.ndarray:
    """Linear map M (6, 6): ``[rho; rho_dot] = M roe`` (rho [m], rho_dot [m/s], roe dimensionless).

    First-order exact for any eccentricity. Position rows: the linearised deputy position in the
    chief RTN frame, rho_R = dr, rho_T = r (dargp + df + cos i dO), rho_N = r (sin u di -
    cos u sin i dO) with dr/da = r/a, dr/de = -a cos f, dr/dM = a e sin f/eta, df/dM = k^2/eta^3,
    df/de = sin f (1 + k)/eta^2 (k = 1 + e cos f, u = argp + f the TRUE argument of latitude),
    and the ROE -> (de, e dargp, dM, dO) Jacobian substituted -- the same map as [SD] App. A
    (rho = r Psi1 Psi2 roe, D'Amico 2005) written out with no 1/e terms, so it stays regular
    at e = 0. Velocity rows: the time derivative of the position rows in the rotating frame
    (rho_dot = dT/df fdot roe + T[:, 1] dlambda_dot, fdot = n k^2/eta^3, dlambda_dot =
    -1.5 n da, all else constant under two-body motion). Raises InputError for |sin i| < 1e-8.
    """
    c = _check_elements(chief, "chief")
    mu = _check_mu(mu)
    si = _check_sin_i(c)
    a, e, i, w = c.a, c.e, c.i, c.argp
    cot_i = math.cos(i) / si
    n = math.sqrt(mu / a**3)
    f = c.true_anomaly
    cf, sf = math.cos(f), math.sin(f)
    cw, sw = math.cos(w), math.sin(w)
    cu, su = math.cos(w + f), math.sin(w + f)
    eta2 = 1.0 - e * e
    eta = math.sqrt(eta2)
    eta3 = eta2 * eta
    k = 1.0 + e * cf
    r = a * eta2 / k
    fdot = n * k * k / eta3
    dr_df = r * e * sf / k
    # g = (1 - k^2/eta^3)/e without cancellation: (eta^3 - 1)/e = -e (eta^2 + eta + 1)/(1 + eta)
    g = (-e * (eta2 + eta + 1.0) / (1.0 + eta) - 2.0 * cf - e * cf * cf) / eta3
    dg_df = 2.0 * sf * k / eta3
    s1k = sf * (1.0 + k) / eta2  # df/de
    ds1k_df = (2.0 * cf + e * math.cos(2.0 * f)) / eta2
    h1 = -g * sw + s1k * cw  # rho_T / r per dex
    h2 = g * cw + s1k * sw  # rho_T / r per dey
    dh1 = -dg_df * sw + ds1k_df * cw
    dh2 = dg_df * cw + ds1k_df * sw

    T = np.zeros((3, 6))
    T[0] = [
        r,
        a * e * sf / eta,
        -a * cf * cw + a * sf * sw / eta,
        -a * cf * sw - a * sf * cw / eta,
        0.0,
        -a * e * sf / eta * cot_i,
    ]
    T[1] = [0.0, a * k / eta, r * h1, r * h2, 0.0, r * e * g * cot_i]
    T[2] = [0.0, 0.0, 0.0, 0.0, r * su, -r * cu]

    dT = np.zeros((3, 6))  # dT/df
    dT[0] = [
        dr_df,
        a * e * cf / eta,
        a * sf * cw + a * cf * sw / eta,
        a * sf * sw - a * cf * cw / eta,
        0.0,
        -a * e * cf / eta * cot_i,
    ]
    dT[1] = [
        0.0,
        -a * e * sf / eta,
        dr_df * h1 + r * dh1,
        dr_df * h2 + r * dh2,
        0.0,
        (dr_df * g + r * dg_df) * e * cot_i,
    ]
    dT[2] = [0.0, 0.0, 0.0, 0.0, dr_df * su + r * cu, -dr_df * cu + r * su]

    V = fdot * dT
    V[:, 0] += -1.5 * n * T[:, 1]
    return np.vstack([T, V])


def roe_to_rtn(roe, chief: KeplerianElements, mu=MU_EARTH) -> tuple[np.ndarray, np.ndarray]:
    """RTN position (3,) [m] and rotating-frame velocity (3,) [m/s] of the deputy, first order."""
    roe = as_array(roe, (6,), "roe")
    x = roe_to_rtn_matrix(chief, mu=mu) @ roe
    return x[:3], x[3:]


def rtn_to_roe(position, velocity, chief: KeplerianElements, mu=MU_EARTH) -> np.ndarray:
    """Inverse of `roe_to_rtn`: solves the 6x6 system ``M roe = [rho; rho_dot]`` exactly."""
    rho = as_array(position, (3,), "position")
    rho_dot = as_array(velocity, (3,), "velocity")
    return np.linalg.solve(roe_to_rtn_matrix(chief, mu=mu), np.concatenate([rho, rho_dot]))


# --------------------------------------------------------------------------------------------
# State transition
# --------------------------------------------------------------------------------------------
def stm_keplerian(chief: KeplerianElements, dt, mu=MU_EARTH) -> np.ndarray:
    """Keplerian ROE STM (6, 6) over ``dt`` ([SD] Eq. 7): identity except dlambda -= 1.5 n dt da.

    Exact to first order for any eccentricity: the only two-body change of the qns ROE is
    d(dlambda)/dt = n_d - n_c = -1.5 n da + O(da^2).
    """
    c = _check_elements(chief, "chief")
    dt = _check_scalar(dt, "dt")
    n = math.sqrt(_check_mu(mu) / c.a**3)
    phi = np.eye(6)
    phi[1, 0] = -1.5 * n * dt
    return phi


def _j2_factors(c: KeplerianElements, mu: float, j2: float, r_earth: float):
    """kappa and the factors of [KGD] Eqs. 14-16."""
    eta = math.sqrt(1.0 - c.e * c.e)
    kappa = 0.75 * j2 * r_earth**2 * math.sqrt(mu) / (c.a**3.5 * eta**4)
    return eta, kappa


def propagate_mean_elements_j2(
    chief: KeplerianElements, dt, mu=MU_EARTH, j2=J2, r_earth=R_EARTH
) -> KeplerianElements:
    """Secular first-order J2 drift of MEAN elements over ``dt`` ([V] Eq. 9-41; [KGD] Eq. 13).

    a, e, i constant; with kappa = (3/4) J2 R^2 sqrt(mu) / (a^3.5 eta^4) = (3/4) n J2 (R/p)^2:
    raan_dot = -2 kappa cos i, argp_dot = kappa (5 cos^2 i - 1),
    M_dot = n + kappa eta (3 cos^2 i - 1). Angles are returned in [0, 2 pi).
    """
    c = _check_elements(chief, "chief")
    dt = _check_scalar(dt, "dt")
    mu = _check_mu(mu)
    j2 = _check_scalar(j2, "j2")
    r_earth = _check_scalar(r_earth, "r_earth")
    eta, kappa = _j2_factors(c, mu, j2, r_earth)
    n = math.sqrt(mu / c.a**3)
    ci2 = math.cos(c.i) ** 2
    return c.replace(
        raan=_wrap_2pi(c.raan - 2.0 * kappa * math.cos(c.i) * dt),
        argp=_wrap_2pi(c.argp + kappa * (5.0 * ci2 - 1.0) * dt),
        mean_anomaly=_wrap_2pi(c.mean_anomaly + (n + kappa * eta * (3.0 * ci2 - 1.0)) * dt),
    )


def stm_j2(chief: KeplerianElements, dt, mu=MU_EARTH, j2=J2, r_earth=R_EARTH) -> np.ndarray:
    """J2 STM (6, 6) of the MEAN quasi-nonsingular ROE over ``dt`` ([KGD] Eq. A6, Eqs. 14-16).

    ``chief`` holds the chief MEAN elements at the start of the step (propagate them with
    `propagate_mean_elements_j2`). Includes Keplerian drift, the J2 drift of dlambda, the
    rotation of the relative eccentricity vector at argp_dot and the diy drift from the
    differential nodal regression. Reduces to `stm_keplerian` for j2 = 0.
    """
    c = _check_elements(chief, "chief")
    tau = _check_scalar(dt, "dt")
    mu = _check_mu(mu)
    j2 = _check_scalar(j2, "j2")
    r_earth = _check_scalar(r_earth, "r_earth")
    eta, kappa = _j2_factors(c, mu, j2, r_earth)
    n = math.sqrt(mu / c.a**3)
    ci, si = math.cos(c.i), math.sin(c.i)
    E = 1.0 + eta
    F = 4.0 + 3.0 * eta
    G = 1.0 / eta**2
    P = 3.0 * ci * ci - 1.0
    Q = 5.0 * ci * ci - 1.0
    S = math.sin(2.0 * c.i)
    T = si * si
    w_dot = kappa * Q
    w_f = c.argp + w_dot * tau
    exi, eyi = c.e * math.cos(c.argp), c.e * math.sin(c.argp)
    exf, eyf = c.e * math.cos(w_f), c.e * math.sin(w_f)
    cwt, swt = math.cos(w_dot * tau), math.sin(w_dot * tau)
    kt = kappa * tau
    return np.array(
        [
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [
                -(1.5 * n + 3.5 * kappa * E * P) * tau,
                1.0,
                kt * exi * F * G * P,
                kt * eyi * F * G * P,
                -kt * F * S,
                0.0,
            ],
            [
                3.5 * kt * eyf * Q,
                0.0,
                cwt - 4.0 * kt * exi * eyf * G * Q,
                -swt - 4.0 * kt * eyi * eyf * G * Q,
                5.0 * kt * eyf * S,
                0.0,
            ],
            [
                -3.5 * kt * exf * Q,
                0.0,
                swt + 4.0 * kt * exi * exf * G * Q,
                cwt + 4.0 * kt * eyi * exf * G * Q,
                -5.0 * kt * exf * S,
                0.0,
            ],
            [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            [
                3.5 * kt * S,
                0.0,
                -4.0 * kt * exi * G * S,
                -4.0 * kt * eyi * G * S,
                2.0 * kt * T,
                1.0,
            ],
        ]
    )


def gmst_rad(epoch_iso: str, t_s: float) -> float:
    """Greenwich mean sidereal angle (rad, in [0, 2 pi)) at `t_s` seconds after the ISO epoch
    (IAU 1982 linear form, ~0.1 s; UTC taken for UT1; an empty epoch is J2000.0): the Earth
    rotation angle with ECEF = R3(gmst) ECI. Only the look of the rendered Earth depends on it."""
    from datetime import UTC, datetime

    s = epoch_iso.replace("Z", "+00:00") if epoch_iso else "2000-01-01T12:00:00+00:00"
    dt = datetime.fromisoformat(s)
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    jd = dt.timestamp() / 86400.0 + JD_UNIX_EPOCH + t_s / 86400.0
    deg = GMST_J2000_DEG + GMST_RATE_DEG_PER_DAY * (jd - JD_J2000)
    return math.radians(deg % 360.0)


__all__ = [
    "GMST_J2000_DEG",
    "GMST_RATE_DEG_PER_DAY",
    "J2",
    "JD_J2000",
    "JD_UNIX_EPOCH",
    "MU_EARTH",
    "R_EARTH",
    "R_EARTH_WGS84",
    "KeplerianElements",
    "gmst_rad",
    "elements_from_roe",
    "propagate_mean_elements_j2",
    "relative_rtn",
    "roe_from_elements",
    "roe_to_rtn",
    "roe_to_rtn_matrix",
    "rtn_matrix",
    "rtn_to_roe",
    "solve_kepler",
    "stm_j2",
    "stm_keplerian",
    "wrap_angle",
]
