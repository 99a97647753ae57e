"""Scenario files: TOML (tomllib) validated into frozen dataclasses.

A scenario fixes everything a simulation run needs: the servicer orbit and spacecraft, the target
relative orbit (``a * ROE`` in metres), the initial relative attitude and angular velocity, the
camera, the measurement generator, the filter's initial errors and tuning, the truth force model
and the data outages. The schema, every field's unit and default, is in ``docs/scenarios.md``.

Degrees appear only in the file (names ending in ``_deg`` / ``_deg_s``); the dataclasses keep
the file's values and offer SI accessors (``OrbitConfig.elements()``,
``AttitudeConfig.omega_t0``...). Every validation failure raises
:class:`spacepose.errors.ConfigError` with a one-line message naming the dotted field, e.g.
``measurements.interval_s must be > 0, got -1``.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from spacepose.errors import ConfigError
from spacepose.orbits import MU_EARTH, KeplerianElements
from spacepose.validation import check_inertia_tensor, check_perigee, check_scenario_size, plain

__all__ = [
    "AttitudeConfig",
    "CameraConfig",
    "FilterConfig",
    "MeasurementConfig",
    "OrbitConfig",
    "OutageConfig",
    "RoeConfig",
    "Scenario",
    "ServicerConfig",
    "SpacecraftConfig",
    "TargetConfig",
    "TWO_BODY_TRUTH",
    "TruthConfig",
    "box_inertia",
    "list_scenarios",
    "load_scenario",
    "save_scenario",
    "scenario_from_dict",
    "scenario_to_toml",
    "with_overrides",
]

_REQUIRED = object()
_PACKAGE = "spacepose"
_SCENARIO_DIR = "scenarios"

GRAVITY_MODELS = ("GGM05S", "EGM2008_120", "JGM3")

# overrides (`with_overrides`) that make the truth two-body: no geopotential, drag, SRP or
# third bodies (tests and benchmarks against the Keplerian ROE model)
TWO_BODY_TRUTH = MappingProxyType(
    {"truth.gravity_degree": 0, "truth.drag": False, "truth.srp": False, "truth.sun_moon": False}
)
DRAG_MODELS = ("nrlmsise00", "harris-priester")
FILTER_DYNAMICS = ("keplerian", "j2")
# Explicit camera fields understood by spacepose.camera.Camera.from_dict.
CAMERA_FIELDS = (
    "name",
    "width",
    "height",
    "K",
    "focal_length_m",
    "pixel_pitch_m",
    "principal_point_px",
    "dist_opencv_k1_k2_p1_p2_k3",
)
# Maximum degree of the bundled gravity fields (brahe 1.8 data files).
_MAX_GRAVITY_DEGREE = {"GGM05S": 180, "EGM2008_120": 120, "JGM3": 70}

# --------------------------------------------------------------------------------------------
# Spacecraft defaults (docs/scenarios.md, "Spacecraft defaults").
# Mango (PRISMA servicer): ~150 kg, body ~0.75 x 0.75 x 0.82 m with two deployed solar panels,
# three-axis controlled with the camera looking along -T. Tango (target): ~40 kg, body
# 0.56 x 0.55 x 0.30 m plus one fixed 0.56 x 0.75 m panel, tumbling. Areas are assumptions
# (no datasheet values): Tango's is the mean projected area of a tumbling box + plate
# (S_box / 4 + A_panel / 2 = 0.32 + 0.21 m^2).
# --------------------------------------------------------------------------------------------
_SERVICER_DEFAULTS = {
    "mass_kg": 150.0,
    "drag_area_m2": 1.0,
    "cd": 2.2,
    "srp_area_m2": 1.8,
    "cr": 1.3,
    "body_size_m": (0.75, 0.75, 0.82),
}
_TARGET_DEFAULTS = {
    "model": "tango",
    "mass_kg": 40.0,
    "drag_area_m2": 0.53,
    "cd": 2.2,
    "srp_area_m2": 0.53,
    "cr": 1.3,
    "body_size_m": (0.56, 0.55, 0.30),
}


# ============================================================================================
# Dataclasses
# ============================================================================================
@dataclass(frozen=True)
class OrbitConfig:
    """Osculating Keplerian elements of the servicer at the epoch (file units: m, degrees)."""

    a_m: float
    e: float
    i_deg: float
    raan_deg: float
    argp_deg: float
    mean_anomaly_deg: float

    def elements(self) -> KeplerianElements:
        """The elements in SI / radians."""
        return KeplerianElements(
            self.a_m,
            self.e,
            math.radians(self.i_deg),
            math.radians(self.raan_deg),
            math.radians(self.argp_deg),
            math.radians(self.mean_anomaly_deg),
        )


@dataclass(frozen=True)
class SpacecraftConfig:
    """Mass and surface properties (cannonball drag and SRP) and inertia of one spacecraft.

    ``inertia_kg_m2`` is always the full 3x3 tensor in body axes (a file may give 3 principal
    moments); when the file omits it, it is the solid-box value of ``mass_kg`` and
    ``body_size_m`` (:func:`box_inertia`) and ``inertia_from_box`` is True.
    """

    mass_kg: float
    drag_area_m2: float
    cd: float
    srp_area_m2: float
    cr: float
    body_size_m: tuple[float, float, float]
    inertia_kg_m2: tuple[tuple[float, float, float], ...]
    inertia_from_box: bool = True
    model: str | None = None

    @property
    def inertia(self) -> np.ndarray:
        """Inertia tensor (3, 3) [kg m^2] in body axes."""
        return np.array(self.inertia_kg_m2, dtype=float)

    @property
    def brahe_params(self) -> np.ndarray:
        """brahe's parameter vector ``[mass, drag_area, Cd, srp_area, Cr]``."""
        return np.array([self.mass_kg, self.drag_area_m2, self.cd, self.srp_area_m2, self.cr])

    @property
    def ballistic_coefficient_m2_kg(self) -> float:
        """Cd A / m [m^2/kg] (drag acceleration = 0.5 rho v^2 Cd A / m)."""
        return self.cd * self.drag_area_m2 / self.mass_kg

    @property
    def srp_coefficient_m2_kg(self) -> float:
        """Cr A / m [m^2/kg] (SRP acceleration = P_sun Cr A / m)."""
        return self.cr * self.srp_area_m2 / self.mass_kg

    def load_model(self):
        """The target wireframe (``spacepose.models.load_wireframe(model)``); ConfigError passes
        through for an unknown name."""
        if self.model is None:
            raise ConfigError("this spacecraft has no model (only the target has one)")
        from spacepose.models import load_wireframe

        return load_wireframe(self.model)


@dataclass(frozen=True)
class ServicerConfig:
    orbit: OrbitConfig
    spacecraft: SpacecraftConfig


@dataclass(frozen=True)
class RoeConfig:
    """Initial quasi-nonsingular ROE of the target (servicer chief) times the servicer a [m]."""

    da: float
    dlambda: float
    dex: float
    dey: float
    dix: float
    diy: float

    def as_array(self) -> np.ndarray:
        """``a_s * [da, dlambda, dex, dey, dix, diy]`` (6,) [m]."""
        return np.array([self.da, self.dlambda, self.dex, self.dey, self.dix, self.diy])

    def roe(self, a_m: float) -> np.ndarray:
        """Dimensionless ROE (6,) for the servicer semi-major axis ``a_m``."""
        return self.as_array() / a_m


@dataclass(frozen=True)
class AttitudeConfig:
    """Initial relative attitude ``q_s_t`` (normalised) and relative angular velocity of T with
    respect to S in target axes [deg/s]."""

    q_s_t: tuple[float, float, float, float]
    omega_deg_s: tuple[float, float, float]

    @property
    def q_s_t0(self) -> np.ndarray:
        return np.array(self.q_s_t, dtype=float)

    @property
    def omega_t0(self) -> np.ndarray:
        """Relative angular velocity at t0 [rad/s], target axes."""
        return np.radians(np.array(self.omega_deg_s, dtype=float))


@dataclass(frozen=True)
class TargetConfig:
    roe_m: RoeConfig
    attitude: AttitudeConfig
    spacecraft: SpacecraftConfig


@dataclass(frozen=True)
class CameraConfig:
    """Camera intrinsics source and pointing.

    ``preset``: a preset name of ``spacepose.camera`` or a JSON file; or ``intrinsics``: the
    explicit fields of ``Camera.from_dict`` (exactly one of the two). The camera frame is the
    servicer frame; its boresight C3 is held along ``boresight_rtn`` and the image-down axis C2
    along the part of ``image_down_rtn`` normal to it (both unit vectors in RTN).
    """

    preset: str | None = "prisma"
    intrinsics: Mapping[str, Any] | None = None
    boresight_rtn: tuple[float, float, float] = (0.0, -1.0, 0.0)
    image_down_rtn: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def load(self):
        """The ``spacepose.camera.Camera``; its ConfigError passes through."""
        from spacepose.camera import load_camera

        if self.intrinsics is not None:
            return load_camera(dict(self.intrinsics))
        return load_camera(self.preset)

    @property
    def R_rtn_c(self) -> np.ndarray:
        """(3, 3) camera/servicer axes -> RTN: columns are C1, C2, C3 in RTN.

        C3 = boresight, C2 = normalised component of ``image_down_rtn`` normal to C3,
        C1 = C2 x C3 (right-handed; x right, y down, z forward in the image).
        """
        c3 = np.array(self.boresight_rtn, dtype=float)
        d = np.array(self.image_down_rtn, dtype=float)
        c2 = d - (d @ c3) * c3
        c2 /= np.linalg.norm(c2)
        c1 = np.cross(c2, c3)
        return np.column_stack([c1, c2, c3])

    @property
    def R_c_rtn(self) -> np.ndarray:
        """(3, 3) RTN -> camera (the transpose of :attr:`R_rtn_c`)."""
        return self.R_rtn_c.T


@dataclass(frozen=True)
class MeasurementConfig:
    """Line-segment measurement generator (Sharma & D'Amico, Results)."""

    interval_s: float = 1.0
    lines: int = 4
    pixel_noise_px: float = 5.0
    seed: int = 1
    min_length_px: float = 20.0


@dataclass(frozen=True)
class FilterConfig:
    """Initial errors (paper Table 3) and tuning of the navigation filter.

    Initial errors are 1-sigma-like magnitudes in camera axes (position, velocity; attitude about
    the camera axes). Noise densities are square roots of continuous white-noise PSDs.
    """

    position_error_m: tuple[float, float, float] = (0.1, 0.1, 0.1)
    attitude_error_deg: tuple[float, float, float] = (1.0, 1.0, 10.0)
    velocity_error_m_s: tuple[float, float, float] = (1.0, 1.0, 1.0)
    omega_error_deg_s: tuple[float, float, float] = (0.6, 0.6, 0.6)
    dynamics: str = "keplerian"
    accel_noise_m_s2: float = 5e-6
    alpha_noise_rad_s2: float = 1e-4
    alpha_noise_euler_rad_s2: float = 3e-5
    gate_sigma: float = 5.0
    min_sin_angle: float = 2e-3
    iterations: int = 10
    rate_model: str = "inertial"
    attitude_dynamics: str = "euler"
    # inertia for "euler": estimated (the prior is inertia_kg_m2 if given, else the model's
    # homogeneous-solid inertia) or, with estimate_inertia = false, fixed at inertia_kg_m2
    inertia_kg_m2: tuple | None = None
    estimate_inertia: bool = True
    inertia_ratio_sigma: float = 0.3
    inertia_axes_sigma_deg: float = 10.0
    inertia_walk: float = 3e-3
    # the Euler model includes the gravity-gradient torque (with the estimated inertia's shape)
    gravity_gradient: bool = True
    # the inertia states run only while the rate is this far from the angular momentum (deg)
    inertia_excitation_deg: float = 2.0
    adaptive_noise: bool = True
    adapt_time_s: float = 300.0
    # empirical differential acceleration (RTN, Gauss-Markov): drag and SRP between the two
    empirical_accel: bool = True
    empirical_accel_time_s: float = 1000.0
    empirical_accel_floor_m_s2: float = 1e-8
    empirical_accel_ballistic_m2_kg: float = 0.02
    # track initiation: epochs of lines fitted by batch least squares before the MEKF starts
    # (0: start the MEKF from the a-priori state, as the paper); after a lost track, re-acquire
    initiation_fixes: int = 5
    reacquire: bool = True
    # a bank of filters over the inertia prior's shapes (permuted and dual second moments),
    # started once the Euler model has run 10 s and resolved by likelihood within this time
    inertia_bank: bool = True
    inertia_bank_time_s: float = 600.0


@dataclass(frozen=True)
class TruthConfig:
    """Force model of the orbit truth (brahe NumericalOrbitPropagator)."""

    gravity_degree: int = 40
    gravity_model: str = "GGM05S"
    drag: bool = True
    drag_model: str = "nrlmsise00"
    srp: bool = True
    sun_moon: bool = True
    integrator_step_s: float = 1.0
    # the target's attitude feels the gravity-gradient torque; None (the default) = on unless
    # the Earth is a point mass ("two-body mode"); see `gravity_gradient_on`
    gravity_gradient: bool | None = None

    @property
    def gravity_gradient_on(self) -> bool:
        if self.gravity_gradient is None:
            return self.gravity_degree > 0
        return bool(self.gravity_gradient)


@dataclass(frozen=True)
class OutageConfig:
    """Data gaps ``[[t0, t1], ...]`` [s from the epoch]: no measurements for t0 <= t <= t1."""

    intervals_s: tuple[tuple[float, float], ...] = ()

    def mask(self, t) -> np.ndarray:
        """Boolean array, True where ``t`` (s) falls in an outage."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape, dtype=bool)
        for t0, t1 in self.intervals_s:
            out |= (t >= t0) & (t <= t1)
        return out


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build with :func:`load_scenario` / :func:`scenario_from_dict`."""

    name: str
    epoch: str
    duration_s: float
    step_s: float
    servicer: ServicerConfig
    target: TargetConfig
    camera: CameraConfig = field(default_factory=CameraConfig)
    measurements: MeasurementConfig = field(default_factory=MeasurementConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    truth: TruthConfig = field(default_factory=TruthConfig)
    outages: OutageConfig = field(default_factory=OutageConfig)
    description: str = ""
    duration_is_period: bool = field(default=False, compare=False)
    source: str | None = field(default=None, compare=False)

    @property
    def epoch_datetime(self) -> datetime:
        """The epoch as a timezone-aware UTC datetime."""
        return _parse_epoch(self.epoch, "epoch")

    @property
    def n_steps(self) -> int:
        """Number of truth samples: floor(duration / step) + 1 (t = 0 included)."""
        return int(math.floor(self.duration_s / self.step_s + 1e-9)) + 1

    @property
    def times(self) -> np.ndarray:
        """Truth sample times (n_steps,) [s from the epoch]: k * step_s."""
        return np.arange(self.n_steps, dtype=float) * self.step_s

    @property
    def measurement_times(self) -> np.ndarray:
        """Measurement times [s]: multiples of measurements.interval_s (t > 0) within the
        duration, outages removed."""
        every = int(round(self.measurements.interval_s / self.step_s))
        t = self.times[every::every]
        return t[~self.outages.mask(t)]

    def to_dict(self) -> dict:
        """The scenario as a TOML-schema dict (file units); ``scenario_from_dict`` inverts it."""
        return _to_dict(self)

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """A copy with dotted-key overrides, validated again (see :func:`with_overrides`)."""
        return with_overrides(self, overrides)


# ============================================================================================
# Validation helpers
# ============================================================================================
def _fmt(v) -> str:
    return repr(v) if isinstance(v, str) else str(v)


def _typename(v) -> str:
    return type(v).__name__


def _suggest(key: str, allowed) -> str:
    by_lower = {a.lower(): a for a in sorted(allowed)}
    close = difflib.get_close_matches(key.lower(), list(by_lower), n=1, cutoff=0.6)
    return f" (did you mean '{by_lower[close[0]]}'?)" if close else ""


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class _Table:
    """One TOML table at dotted ``path``: rejects unknown keys up front, then typed getters."""

    def __init__(self, data, path: str, keys, tables=()):
        self.path = path
        if not isinstance(data, Mapping):
            raise ConfigError(f"{path} must be a table, got {_fmt(data)} ({_typename(data)})")
        self.data = data
        allowed = set(keys) | set(tables)
        for k in data:
            if k not in allowed:
                raise ConfigError(f"unknown field '{self.name(k)}'{_suggest(k, allowed)}")

    def name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=_REQUIRED):
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise ConfigError(f"missing required field '{self.name(key)}'")
        return default

    def table(self, key: str) -> Mapping:
        return self.data.get(key, {})

    def number(self, key, default=_REQUIRED, *, gt=None, ge=None, lt=None, le=None) -> float:
        v = self.raw(key, default)
        name = self.name(key)
        if not _is_number(v):
            raise ConfigError(f"{name} must be a number, got {_fmt(v)} ({_typename(v)})")
        fv = float(v)
        if not math.isfinite(fv):
            raise ConfigError(f"{name} must be finite, got {fv}")
        _check_range(name, fv, gt, ge, lt, le, shown=v)
        return fv

    def integer(self, key, default=_REQUIRED, *, ge=None, le=None) -> int:
        v = self.raw(key, default)
        name = self.name(key)
        if not isinstance(v, int) or isinstance(v, bool):
            raise ConfigError(f"{name} must be an integer, got {_fmt(v)} ({_typename(v)})")
        _check_range(name, v, None, ge, None, le)
        return int(v)

    def boolean(self, key, default=_REQUIRED) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise ConfigError(
                f"{self.name(key)} must be true or false, got {_fmt(v)} ({_typename(v)})"
            )
        return v

    def string(self, key, default=_REQUIRED, choices=None) -> str:
        v = self.raw(key, default)
        name = self.name(key)
        if not isinstance(v, str):
            raise ConfigError(f"{name} must be a string, got {_fmt(v)} ({_typename(v)})")
        if choices is not None and v not in choices:
            raise ConfigError(
                f"{name} must be one of {list(choices)}, got {v!r}{_suggest(v, choices)}"
            )
        return v

    def vector(self, key, n: int, default=_REQUIRED, *, ge=None) -> tuple[float, ...]:
        v = self.raw(key, default)
        return _vector(self.name(key), v, n, ge=ge)


def _check_range(name, v, gt, ge, lt, le, shown=None) -> None:
    got = _fmt(v if shown is None else shown)
    if gt is not None and not v > gt:
        raise ConfigError(f"{name} must be > {gt:g}, got {got}")
    if ge is not None and not v >= ge:
        raise ConfigError(f"{name} must be >= {ge:g}, got {got}")
    if lt is not None and not v < lt:
        raise ConfigError(f"{name} must be < {lt:g}, got {got}")
    if le is not None and not v <= le:
        raise ConfigError(f"{name} must be <= {le:g}, got {got}")


def _vector(name: str, v, n: int, *, ge=None) -> tuple[float, ...]:
    if not isinstance(v, list | tuple) or len(v) != n or not all(_is_number(x) for x in v):
        raise ConfigError(f"{name} must be a list of {n} numbers, got {_fmt(v)}")
    out = tuple(float(x) for x in v)
    if not all(math.isfinite(x) for x in out):
        raise ConfigError(f"{name} must be finite, got {list(out)}")
    if ge is not None and any(x < ge for x in out):
        raise ConfigError(f"{name} must be >= {ge:g} element-wise, got {list(out)}")
    return out


def _unit_vector(name: str, v: tuple[float, ...]) -> tuple[float, ...]:
    n = math.sqrt(sum(x * x for x in v))
    if n < 1e-9:
        raise ConfigError(f"{name} must be a non-zero vector, got {list(v)}")
    return tuple(x / n for x in v)


def _parse_epoch(value, name: str) -> datetime:
    if isinstance(value, datetime):  # a TOML datetime literal
        dt = value
    elif isinstance(value, str):
        try:
            dt = datetime.fromisoformat(value.strip())
        except ValueError as exc:
            raise ConfigError(
                f"{name} must be an ISO 8601 UTC time like '2011-06-01T00:00:00Z', got {value!r}"
            ) from exc
    else:
        raise ConfigError(f"{name} must be a string, got {_fmt(value)} ({_typename(value)})")
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    elif dt.utcoffset().total_seconds() != 0.0:
        raise ConfigError(f"{name} must be in UTC (suffix 'Z'), got {_fmt(value)}")
    return dt.astimezone(UTC)


def _epoch_string(dt: datetime) -> str:
    s = dt.strftime("%Y-%m-%dT%H:%M:%S")
    if dt.microsecond:
        s += f".{dt.microsecond:06d}".rstrip("0")
    return s + "Z"


def box_inertia(mass_kg: float, size_m) -> np.ndarray:
    """Principal inertia (3, 3) of a homogeneous box of ``mass_kg`` and edges ``size_m`` (x, y,
    z): I_xx = m (y^2 + z^2) / 12, etc."""
    x, y, z = (float(s) for s in size_m)
    m = float(mass_kg)
    return np.diag([m * (y * y + z * z), m * (x * x + z * z), m * (x * x + y * y)]) / 12.0


def _inertia(name: str, v) -> tuple[tuple[float, float, float], ...]:
    if isinstance(v, list | tuple) and len(v) == 3 and all(_is_number(x) for x in v):
        J = np.diag(_vector(name, v, 3))
    elif (
        isinstance(v, list | tuple) and len(v) == 3 and all(isinstance(r, list | tuple) for r in v)
    ):
        J = np.array([_vector(f"{name}[{k}]", r, 3) for k, r in enumerate(v)])
    else:
        raise ConfigError(
            f"{name} must be 3 principal moments or a 3x3 matrix [kg m^2], got {_fmt(v)}"
        )
    check_inertia_tensor(J, name, ConfigError)
    return tuple(tuple(float(x) for x in row) for row in J)


# ============================================================================================
# Section parsers
# ============================================================================================
_ORBIT_KEYS = ("a_m", "e", "i_deg", "raan_deg", "argp_deg", "mean_anomaly_deg")
_SC_KEYS = ("mass_kg", "drag_area_m2", "cd", "srp_area_m2", "cr", "inertia_kg_m2", "body_size_m")
_ROE_KEYS = ("da", "dlambda", "dex", "dey", "dix", "diy")
_CAMERA_KEYS = ("preset", "boresight_rtn", "image_down_rtn") + CAMERA_FIELDS
_MEAS_KEYS = ("interval_s", "lines", "pixel_noise_px", "seed", "min_length_px")
_FILTER_VEC_KEYS = (
    "position_error_m",
    "attitude_error_deg",
    "velocity_error_m_s",
    "omega_error_deg_s",
)
_FILTER_NUM_KEYS = (
    "accel_noise_m_s2",
    "alpha_noise_rad_s2",
    "alpha_noise_euler_rad_s2",
    "gate_sigma",
    "min_sin_angle",
)
_FILTER_INERTIA_KEYS = (
    "estimate_inertia",
    "inertia_ratio_sigma",
    "inertia_axes_sigma_deg",
    "inertia_walk",
    "gravity_gradient",
    "inertia_excitation_deg",
    "adaptive_noise",
    "adapt_time_s",
    "empirical_accel",
    "empirical_accel_time_s",
    "empirical_accel_floor_m_s2",
    "empirical_accel_ballistic_m2_kg",
    "initiation_fixes",
    "reacquire",
    "inertia_bank",
    "inertia_bank_time_s",
)
_TRUTH_KEYS = (
    "gravity_degree",
    "gravity_model",
    "drag",
    "drag_model",
    "srp",
    "sun_moon",
    "integrator_step_s",
    "gravity_gradient",
)
_TOP_KEYS = ("name", "description", "epoch", "duration_s", "step_s")
_TOP_TABLES = ("servicer", "target", "camera", "measurements", "filter", "truth", "outages")


def _parse_orbit(data) -> OrbitConfig:
    t = _Table(data, "servicer.orbit", _ORBIT_KEYS)
    a = t.number("a_m", gt=0.0)
    e = t.number("e", ge=0.0, lt=1.0)
    check_perigee(a, e)
    i_deg = t.number("i_deg", ge=0.0, le=180.0)
    if abs(math.sin(math.radians(i_deg))) < 1e-6:
        raise ConfigError(
            f"servicer.orbit.i_deg = {i_deg}: equatorial orbits are singular for the "
            "quasi-nonsingular ROE (diy = dO sin i)"
        )
    return OrbitConfig(
        a,
        e,
        i_deg,
        t.number("raan_deg"),
        t.number("argp_deg"),
        t.number("mean_anomaly_deg"),
    )


def _parse_spacecraft(data, path: str, defaults: dict, with_model: bool, base: Path | None):
    keys = _SC_KEYS + (("model",) if with_model else ())
    t = _Table(data, path, keys)
    mass = t.number("mass_kg", defaults["mass_kg"], gt=0.0)
    size = t.vector("body_size_m", 3, defaults["body_size_m"])
    if any(s <= 0.0 for s in size):
        raise ConfigError(f"{path}.body_size_m must be > 0 element-wise, got {list(size)}")
    if t.has("inertia_kg_m2"):
        inertia = _inertia(f"{path}.inertia_kg_m2", t.raw("inertia_kg_m2"))
        from_box = False
    else:
        inertia = tuple(tuple(float(x) for x in row) for row in box_inertia(mass, size))
        from_box = True
    model = None
    if with_model:
        model = _resolve_path(t.string("model", defaults["model"]), base)
    return SpacecraftConfig(
        mass_kg=mass,
        drag_area_m2=t.number("drag_area_m2", defaults["drag_area_m2"], ge=0.0),
        cd=t.number("cd", defaults["cd"], ge=0.0),
        srp_area_m2=t.number("srp_area_m2", defaults["srp_area_m2"], ge=0.0),
        cr=t.number("cr", defaults["cr"], ge=0.0),
        body_size_m=size,
        inertia_kg_m2=inertia,
        inertia_from_box=from_box,
        model=model,
    )


def _parse_attitude(data) -> AttitudeConfig:
    t = _Table(data, "target.attitude", ("q_s_t", "omega_deg_s"))
    q = t.vector("q_s_t", 4)
    n = math.sqrt(sum(x * x for x in q))
    if abs(n - 1.0) > 1e-2:
        raise ConfigError(
            f"target.attitude.q_s_t must be a unit quaternion [q0, q1, q2, q3] (norm within 1%, "
            f"normalised on load), got |q| = {n:.6g}"
        )
    return AttitudeConfig(tuple(x / n for x in q), t.vector("omega_deg_s", 3))


def _resolve_path(value: str, base: Path | None) -> str:
    """A name stays a name; a path relative to the scenario file becomes absolute."""
    if base is not None and ("/" in value or "\\" in value or "." in value):
        candidate = (base / value).expanduser()
        if candidate.exists():
            return str(candidate.resolve())
    return value


def _parse_camera(data, base: Path | None) -> CameraConfig:
    t = _Table(data, "camera", _CAMERA_KEYS)
    explicit = {k: t.data[k] for k in CAMERA_FIELDS if k in t.data}
    if explicit and t.has("preset"):
        raise ConfigError(
            f"camera.preset cannot be combined with explicit camera fields {sorted(explicit)}"
        )
    if explicit:
        for key in ("width", "height"):
            if key not in explicit:
                raise ConfigError(f"missing required field 'camera.{key}' (explicit camera)")
        preset = None
        intrinsics = MappingProxyType(dict(explicit))
    else:
        preset = _resolve_path(t.string("preset", "prisma"), base)
        intrinsics = None
    bore = _unit_vector("camera.boresight_rtn", t.vector("boresight_rtn", 3, (0.0, -1.0, 0.0)))
    down = _unit_vector("camera.image_down_rtn", t.vector("image_down_rtn", 3, (0.0, 0.0, 1.0)))
    if abs(sum(a * b for a, b in zip(bore, down, strict=True))) > math.cos(math.radians(1.0)):
        raise ConfigError(
            f"camera.image_down_rtn {list(down)} must not be parallel to camera.boresight_rtn "
            f"{list(bore)} (it fixes the roll about the boresight)"
        )
    return CameraConfig(preset, intrinsics, bore, down)


def _parse_measurements(data, step_s: float) -> MeasurementConfig:
    t = _Table(data, "measurements", _MEAS_KEYS)
    interval = t.number("interval_s", 1.0, gt=0.0)
    ratio = interval / step_s
    if abs(ratio - round(ratio)) > 1e-9 * max(ratio, 1.0) or round(ratio) < 1:
        raise ConfigError(
            f"measurements.interval_s must be a positive multiple of step_s = {step_s}, "
            f"got {_fmt(interval)}"
        )
    return MeasurementConfig(
        interval_s=interval,
        lines=t.integer("lines", 4, ge=1),
        pixel_noise_px=t.number("pixel_noise_px", 5.0, gt=0.0),
        seed=t.integer("seed", 1, ge=0),
        min_length_px=t.number("min_length_px", 20.0, ge=0.0),
    )


def _parse_filter(data) -> FilterConfig:
    t = _Table(
        data,
        "filter",
        _FILTER_VEC_KEYS
        + _FILTER_NUM_KEYS
        + ("dynamics", "iterations", "rate_model", "attitude_dynamics", "inertia_kg_m2")
        + _FILTER_INERTIA_KEYS,
    )
    d = FilterConfig()
    kw: dict[str, Any] = {k: t.vector(k, 3, getattr(d, k), ge=0.0) for k in _FILTER_VEC_KEYS}
    kw.update({k: t.number(k, getattr(d, k), ge=0.0) for k in _FILTER_NUM_KEYS})
    if kw["gate_sigma"] <= 0.0:
        raise ConfigError(f"filter.gate_sigma must be > 0, got {kw['gate_sigma']}")
    kw["dynamics"] = t.string("dynamics", d.dynamics, FILTER_DYNAMICS)
    kw["iterations"] = t.integer("iterations", d.iterations, ge=1)
    kw["rate_model"] = t.string("rate_model", d.rate_model, ("inertial", "relative"))
    kw["attitude_dynamics"] = t.string(
        "attitude_dynamics", d.attitude_dynamics, ("constant_rate", "euler")
    )
    if t.raw("inertia_kg_m2", None) is not None:
        kw["inertia_kg_m2"] = _inertia("filter.inertia_kg_m2", t.raw("inertia_kg_m2"))
    kw["estimate_inertia"] = t.boolean("estimate_inertia", d.estimate_inertia)
    kw["inertia_ratio_sigma"] = t.number("inertia_ratio_sigma", d.inertia_ratio_sigma, gt=0.0)
    kw["inertia_axes_sigma_deg"] = t.number(
        "inertia_axes_sigma_deg", d.inertia_axes_sigma_deg, gt=0.0, le=90.0
    )
    kw["inertia_walk"] = t.number("inertia_walk", d.inertia_walk, ge=0.0)
    kw["gravity_gradient"] = t.boolean("gravity_gradient", d.gravity_gradient)
    kw["inertia_excitation_deg"] = t.number(
        "inertia_excitation_deg", d.inertia_excitation_deg, ge=0.0, le=90.0
    )
    kw["adaptive_noise"] = t.boolean("adaptive_noise", d.adaptive_noise)
    kw["adapt_time_s"] = t.number("adapt_time_s", d.adapt_time_s, gt=0.0)
    kw["empirical_accel"] = t.boolean("empirical_accel", d.empirical_accel)
    kw["empirical_accel_time_s"] = t.number(
        "empirical_accel_time_s", d.empirical_accel_time_s, gt=0.0
    )
    kw["empirical_accel_floor_m_s2"] = t.number(
        "empirical_accel_floor_m_s2", d.empirical_accel_floor_m_s2, ge=0.0
    )
    kw["empirical_accel_ballistic_m2_kg"] = t.number(
        "empirical_accel_ballistic_m2_kg", d.empirical_accel_ballistic_m2_kg, ge=0.0
    )
    kw["initiation_fixes"] = t.integer("initiation_fixes", d.initiation_fixes, ge=0)
    if 0 < kw["initiation_fixes"] < 3:
        raise ConfigError(
            f"filter.initiation_fixes must be 0 (off) or >= 3, got {kw['initiation_fixes']}"
        )
    kw["reacquire"] = t.boolean("reacquire", d.reacquire)
    kw["inertia_bank"] = t.boolean("inertia_bank", d.inertia_bank)
    kw["inertia_bank_time_s"] = t.number("inertia_bank_time_s", d.inertia_bank_time_s, gt=0.0)
    if kw["attitude_dynamics"] == "euler" and kw["rate_model"] != "inertial":
        raise ConfigError('filter.attitude_dynamics = "euler" needs rate_model = "inertial"')
    if (
        kw["attitude_dynamics"] == "euler"
        and not kw["estimate_inertia"]
        and kw.get("inertia_kg_m2") is None
    ):
        raise ConfigError(
            'filter.attitude_dynamics = "euler" with estimate_inertia = false needs '
            "filter.inertia_kg_m2 (the filter never reads the truth's inertia)"
        )
    return FilterConfig(**kw)


def _parse_truth(data) -> TruthConfig:
    t = _Table(data, "truth", _TRUTH_KEYS)
    model = t.string("gravity_model", "GGM05S", GRAVITY_MODELS)
    degree = t.integer("gravity_degree", 40, ge=0, le=_MAX_GRAVITY_DEGREE[model])
    if degree == 1:
        raise ConfigError(
            "truth.gravity_degree must be 0 (point mass) or >= 2 (spherical harmonics), got 1"
        )
    return TruthConfig(
        gravity_degree=degree,
        gravity_model=model,
        drag=t.boolean("drag", True),
        drag_model=t.string("drag_model", "nrlmsise00", DRAG_MODELS),
        srp=t.boolean("srp", True),
        sun_moon=t.boolean("sun_moon", True),
        integrator_step_s=t.number("integrator_step_s", 1.0, gt=0.0, le=60.0),
        gravity_gradient=(
            t.boolean("gravity_gradient") if t.raw("gravity_gradient", None) is not None else None
        ),
    )


def _parse_outages(data, duration_s: float) -> OutageConfig:
    t = _Table(data, "outages", ("intervals_s",))
    raw = t.raw("intervals_s", [])
    if not isinstance(raw, list | tuple):
        raise ConfigError(f"outages.intervals_s must be a list of [t0, t1] pairs, got {_fmt(raw)}")
    out = []
    for k, pair in enumerate(raw):
        name = f"outages.intervals_s[{k}]"
        t0, t1 = _vector(name, pair, 2)
        if t0 < 0.0 or t1 <= t0:
            raise ConfigError(f"{name} must satisfy 0 <= t0 < t1, got {[t0, t1]}")
        if t0 > duration_s:
            raise ConfigError(f"{name} starts after the end of the run ({duration_s} s): {t0}")
        out.append((t0, t1))
    return OutageConfig(tuple(out))


# ============================================================================================
# Public API
# ============================================================================================
def scenario_from_dict(
    d: Mapping, *, source: str | None = None, base_dir=None, check_assets: bool = True
) -> Scenario:
    """Validate a TOML-schema dict into a :class:`Scenario`.

    ``base_dir``: directory against which relative camera/model paths are resolved.
    ``check_assets``: also load the camera and the target model once, so an unknown name fails
    here (their loaders' ConfigError passes through unchanged).
    """
    try:
        scenario = _from_dict(d, source, None if base_dir is None else Path(base_dir))
    except ConfigError as exc:
        if source and not str(exc).startswith(f"{source}:"):
            raise ConfigError(f"{source}: {exc}") from exc.__cause__
        raise
    if check_assets:  # the loaders' own ConfigError (naming the unknown camera/model) propagates
        scenario.camera.load()
        scenario.target.spacecraft.load_model()
    return scenario


def _from_dict(d, source, base) -> Scenario:
    top = _Table(d, "", _TOP_KEYS, _TOP_TABLES)
    name = top.string("name")
    if not name.strip():
        raise ConfigError("name must be a non-empty string")
    description = top.string("description", "")
    epoch = _epoch_string(_parse_epoch(top.raw("epoch"), "epoch"))
    step = top.number("step_s", 1.0, gt=0.0)

    serv = _Table(top.table("servicer"), "servicer", (), ("orbit", "spacecraft"))
    orbit = _parse_orbit(serv.raw("orbit"))
    servicer = ServicerConfig(
        orbit,
        _parse_spacecraft(
            serv.table("spacecraft"), "servicer.spacecraft", _SERVICER_DEFAULTS, False, base
        ),
    )
    if top.has("duration_s"):
        duration = top.number("duration_s", gt=0.0)
        from_period = False
    else:
        duration = 2.0 * math.pi * math.sqrt(orbit.a_m**3 / MU_EARTH)
        from_period = True
    if duration < step:
        raise ConfigError(f"duration_s must be >= step_s = {step}, got {duration}")
    check_scenario_size(duration, step)

    tgt = _Table(top.raw("target"), "target", (), ("roe_m", "attitude", "spacecraft"))
    roe_t = _Table(tgt.raw("roe_m"), "target.roe_m", _ROE_KEYS)
    roe = RoeConfig(*(roe_t.number(k) for k in _ROE_KEYS))
    target = TargetConfig(
        roe,
        _parse_attitude(tgt.raw("attitude")),
        _parse_spacecraft(
            tgt.table("spacecraft"), "target.spacecraft", _TARGET_DEFAULTS, True, base
        ),
    )
    sep = float(np.linalg.norm(roe.as_array()))
    if sep < 1e-3:
        raise ConfigError(
            f"target.roe_m describes a target within {sep} m of the servicer (collocated)"
        )

    return Scenario(
        name=name,
        epoch=epoch,
        duration_s=duration,
        step_s=step,
        servicer=servicer,
        target=target,
        camera=_parse_camera(top.table("camera"), base),
        measurements=_parse_measurements(top.table("measurements"), step),
        filter=_parse_filter(top.table("filter")),
        truth=_parse_truth(top.table("truth")),
        outages=_parse_outages(top.table("outages"), duration),
        description=description,
        duration_is_period=from_period,
        source=source,
    )


def _bundled_dir():
    return resources.files(_PACKAGE).joinpath(_SCENARIO_DIR)


def list_scenarios() -> list[str]:
    """Names of the bundled scenarios (``src/spacepose/scenarios/*.toml``)."""
    return sorted(
        p.name[: -len(".toml")] for p in _bundled_dir().iterdir() if p.name.endswith(".toml")
    )


def load_scenario(name_or_path, *, check_assets: bool = True) -> Scenario:
    """A bundled scenario by name (``roe1``, ``roe2``, ``roe3``; see :func:`list_scenarios`) or a
    TOML file path. Raises ConfigError for an unknown name, an unreadable file or invalid
    content."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    key = str(name_or_path)
    path = Path(key).expanduser()
    if path.suffix.lower() == ".toml" or path.exists() or "/" in key:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError as exc:
            raise ConfigError(f"scenario file not found: {path}") from exc
        except OSError as exc:
            raise ConfigError(f"scenario file {path} is not readable: {exc}") from exc
        return _load_text(text, str(path), path.resolve().parent, check_assets)
    names = list_scenarios()
    if key not in names:
        raise ConfigError(f"unknown scenario '{key}'{_suggest(key, names)}: bundled are {names}")
    text = _bundled_dir().joinpath(f"{key}.toml").read_text(encoding="utf-8")
    return _load_text(text, f"{key}.toml", None, check_assets)


def _load_text(text: str, source: str, base: Path | None, check_assets: bool) -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    return scenario_from_dict(data, source=source, base_dir=base, check_assets=check_assets)


def with_overrides(
    scenario: Scenario, overrides: Mapping[str, Any], *, check_assets: bool = False
) -> Scenario:
    """A copy of ``scenario`` with dotted-key overrides, validated again.

    ``with_overrides(s, {"measurements.pixel_noise_px": 10, "truth.drag": False})``. A key may
    name a table and give a dict, which is merged into it. Unknown keys raise ConfigError with
    the closest valid name. A scenario whose duration defaulted to one orbit keeps following
    the (possibly overridden) orbit unless ``duration_s`` is overridden.
    """
    d = scenario.to_dict()
    for dotted, value in overrides.items():
        if not isinstance(dotted, str) or not dotted:
            raise ConfigError(f"override keys must be dotted field names, got {dotted!r}")
        parts = dotted.split(".")
        node = d
        for k, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"override '{dotted}': '{'.'.join(parts[: k + 1])}' is a value")
            node = nxt
        leaf = parts[-1]
        if isinstance(value, Mapping) and isinstance(node.get(leaf), dict):
            node[leaf].update({k: plain(v) for k, v in value.items()})
        else:
            node[leaf] = plain(value)  # numpy scalars/arrays as Python numbers/lists
    try:  # the error names the override, not the scenario file it did not come from
        new = scenario_from_dict(d, check_assets=check_assets)
    except ConfigError as exc:
        keys = ", ".join(str(k) for k in overrides)
        raise ConfigError(f"with overrides {keys}: {exc}") from exc.__cause__
    return replace(new, source=scenario.source)


# ============================================================================================
# Serialisation
# ============================================================================================
def _to_dict(s: Scenario) -> dict:
    def sc(c: SpacecraftConfig, with_model: bool) -> dict:
        out = {
            "mass_kg": c.mass_kg,
            "drag_area_m2": c.drag_area_m2,
            "cd": c.cd,
            "srp_area_m2": c.srp_area_m2,
            "cr": c.cr,
            "body_size_m": list(c.body_size_m),
        }
        if not c.inertia_from_box:
            out["inertia_kg_m2"] = [list(r) for r in c.inertia_kg_m2]
        if with_model:
            out = {"model": c.model, **out}
        return out

    cam: dict[str, Any] = {}
    if s.camera.intrinsics is not None:
        cam.update({k: _plain(v) for k, v in s.camera.intrinsics.items()})
    else:
        cam["preset"] = s.camera.preset
    cam["boresight_rtn"] = list(s.camera.boresight_rtn)
    cam["image_down_rtn"] = list(s.camera.image_down_rtn)
    o = s.servicer.orbit
    f = s.filter
    d: dict[str, Any] = {"name": s.name}
    if s.description:
        d["description"] = s.description
    d["epoch"] = s.epoch
    if not s.duration_is_period:
        d["duration_s"] = s.duration_s
    d["step_s"] = s.step_s
    d["servicer"] = {
        "orbit": {k: getattr(o, k) for k in _ORBIT_KEYS},
        "spacecraft": sc(s.servicer.spacecraft, False),
    }
    d["target"] = {
        "roe_m": {k: getattr(s.target.roe_m, k) for k in _ROE_KEYS},
        "attitude": {
            "q_s_t": list(s.target.attitude.q_s_t),
            "omega_deg_s": list(s.target.attitude.omega_deg_s),
        },
        "spacecraft": sc(s.target.spacecraft, True),
    }
    d["camera"] = cam
    d["measurements"] = {k: getattr(s.measurements, k) for k in _MEAS_KEYS}
    d["filter"] = {
        **{k: list(getattr(f, k)) for k in _FILTER_VEC_KEYS},
        "dynamics": f.dynamics,
        **{k: getattr(f, k) for k in _FILTER_NUM_KEYS},
        "iterations": f.iterations,
        "rate_model": f.rate_model,
        "attitude_dynamics": f.attitude_dynamics,
        **{k: getattr(f, k) for k in _FILTER_INERTIA_KEYS},
    }
    if f.inertia_kg_m2 is not None:
        d["filter"]["inertia_kg_m2"] = _plain(f.inertia_kg_m2)
    d["truth"] = {k: getattr(s.truth, k) for k in _TRUTH_KEYS if getattr(s.truth, k) is not None}
    d["outages"] = {"intervals_s": [list(p) for p in s.outages.intervals_s]}
    return d


def _plain(v):
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v) or math.isinf(v):
            raise ConfigError(f"cannot write non-finite value {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {type(v).__name__} to TOML")


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario as TOML text (``load_scenario`` of it gives an equal Scenario)."""
    lines: list[str] = []

    def emit(table: dict, prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in table.items() if isinstance(v, dict)}
        if prefix and scalars:
            lines.append(f"\n[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs.items():
            emit(v, f"{prefix}.{k}" if prefix else k)

    emit(scenario.to_dict(), "")
    return "\n".join(lines).lstrip("\n") + "\n"


def save_scenario(scenario: Scenario, path) -> Path:
    """Write :func:`scenario_to_toml` to ``path``; returns the path."""
    path = Path(path)
    path.write_text(scenario_to_toml(scenario), encoding="utf-8")
    return path
