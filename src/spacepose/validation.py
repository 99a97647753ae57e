"""Checks made before any computation: output paths, seeds and integers, run sizes, the
physical plausibility of a scenario's start, and the filter's inputs.

One validation path: the TOML loader, ``--set`` (``with_overrides``), the dataclasses and the
Python API all call these functions, so a bad value gives the same one-line message (naming the
field or path) wherever it enters. Every failure is an :class:`~spacepose.errors.InputError`
(or its subclass ConfigError); the CLI turns it into ``error: ...`` and exit code 2.
"""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path

import numpy as np

from .errors import ConfigError, InputError

#: largest number of truth/filter steps of one run (duration_s / step_s + 1): ~34 orbits at
#: 1 s, about 10 min of truth propagation and < 1 GB of arrays on the reference machine
MAX_STEPS = 200_000
#: lowest perigee altitude accepted [m]: below ~120 km an orbit decays within a revolution and
#: the drag model's truth is meaningless
MIN_PERIGEE_ALTITUDE_M = 120e3
#: longest single filter propagation step [s] (one day) and largest rotation the attitude
#: quadrature is asked to span in one step [rad]: bounds predict()'s time and memory
MAX_PREDICT_DT_S = 86400.0
MAX_PREDICT_ROTATION_RAD = 2.0e4
#: smallest camera accepted [px] per side
MIN_CAMERA_PX = 16
#: a run counts as "almost no measurements" when fewer than this fraction of the measurement
#: epochs outside requested outages gave at least one used line
MIN_USED_FRACTION = 0.1


# ---------------------------------------------------------------------------------------------
# scalars
def check_int(value, name: str, *, ge: int | None = None, le: int | None = None) -> int:
    """`value` as a Python int (numpy integers accepted; bools, floats and strings not)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    v = int(value)
    if ge is not None and v < ge:
        raise InputError(f"{name} must be >= {ge}, got {v}")
    if le is not None and v > le:
        raise InputError(f"{name} must be <= {le}, got {v}")
    return v


def check_seed(seed, name: str = "seed") -> int | None:
    """A random seed: None (use the default) or an integer in [0, 2**63)."""
    if seed is None:
        return None
    return check_int(seed, name, ge=0, le=2**63 - 1)


def check_number(value, name: str, *, gt=None, ge=None, le=None) -> float:
    """`value` as a finite float within the bounds (numpy scalars accepted; bools not)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise InputError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {v}")
    if gt is not None and not v > gt:
        raise InputError(f"{name} must be > {gt:g}, got {v:g}")
    if ge is not None and not v >= ge:
        raise InputError(f"{name} must be >= {ge:g}, got {v:g}")
    if le is not None and not v <= le:
        raise InputError(f"{name} must be <= {le:g}, got {v:g}")
    return v


def plain(value):
    """numpy scalars and arrays as Python numbers and lists (for the TOML-schema validators)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


# ---------------------------------------------------------------------------------------------
# output paths
def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_creatable(path: Path, what: str, shown: Path | None = None) -> None:
    """The folder `path` exists or can be made: its nearest existing ancestor (or itself) is a
    writable folder."""
    shown = path if shown is None else shown
    base = _nearest_existing(path)
    if not base.is_dir():
        raise InputError(f"{what} {shown} is under {base}, which is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"{what} {shown}: {base} is not writable")


def check_output_dir(path, what: str = "output folder") -> Path:
    """An output folder that can be created or replaced: not a file, not under a file, and its
    nearest existing ancestor writable (the folder is written beside itself and swapped in)."""
    if path is None or not str(path).strip():
        raise InputError(f"{what} must not be empty")
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise InputError(f"{what} {p} is an existing file, not a folder")
    if p.exists():
        # staged beside the target and swapped in: the parent must take new entries
        parent = p.resolve().parent
        if not os.access(parent, os.W_OK | os.X_OK):
            raise InputError(f"{what} {p}: {parent} is not writable")
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"{what} {p} is not writable")
    else:
        _check_creatable(p.parent, what, p)
    return p


def check_output_file(path, what: str = "output file") -> Path:
    """An output file that can be written: not a folder, its folder creatable and writable."""
    if path is None or not str(path).strip():
        raise InputError(f"{what} must not be empty")
    p = Path(path).expanduser()
    if p.is_dir():
        raise InputError(f"{what} {p} is an existing folder, not a file")
    _check_creatable(p.parent, what, p)
    if p.exists() and not os.access(p, os.W_OK):
        raise InputError(f"{what} {p} is not writable")
    return p


def check_input_file(path, what: str = "input file") -> Path:
    """An existing readable file (a folder is named as such, not as 'not found')."""
    p = Path(path).expanduser()
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder, not a file")
    if not p.exists():
        raise InputError(f"{what} not found: {p}")
    if not os.access(p, os.R_OK):
        raise InputError(f"{what} {p} is not readable")
    return p


# ---------------------------------------------------------------------------------------------
# scenarios and runs
def check_scenario_size(duration_s: float, step_s: float) -> None:
    """Reject runs with more than MAX_STEPS steps before any array is allocated."""
    n = duration_s / step_s + 1
    if n > MAX_STEPS:
        raise ConfigError(
            f"duration_s / step_s = {duration_s:g} / {step_s:g} s gives {n:.3g} steps, more "
            f"than the maximum {MAX_STEPS} (shorten duration_s or lengthen step_s)"
        )


def check_perigee(a_m: float, e: float) -> None:
    """The servicer's perigee must lie above the sensible atmosphere."""
    from .orbits import R_EARTH

    alt = a_m * (1.0 - e) - R_EARTH
    if alt < MIN_PERIGEE_ALTITUDE_M:
        where = "inside the Earth" if alt <= 0 else "inside the sensible atmosphere"
        raise ConfigError(
            f"servicer.orbit.a_m, e give a perigee altitude of {alt / 1e3:.1f} km, {where} "
            f"(minimum {MIN_PERIGEE_ALTITUDE_M / 1e3:g} km)"
        )


def check_window(window_s, duration_s: float, name: str = "window") -> float:
    """An explicit steady-state window: > 0 and not longer than the run."""
    w = check_number(window_s, name, gt=0.0)
    if w > duration_s:
        raise InputError(
            f"{name} = {w:g} s is longer than the run ({duration_s:g} s): the steady state "
            "would include the convergence transient"
        )
    return w


def initial_geometry(scenario, camera=None) -> dict:
    """The target's position in the camera at t0 (t_c, m), its range and its apparent size
    (px) from the scenario's servicer orbit, ROE and pointing (first-order ROE map)."""
    from .orbits import roe_to_rtn_matrix

    chief = scenario.servicer.orbit.elements()
    roe = scenario.target.roe_m.roe(chief.a)
    rho = roe_to_rtn_matrix(chief)[:3] @ roe
    t_c = scenario.camera.R_c_rtn @ rho
    cam = camera if camera is not None else scenario.camera.load()
    rng = float(np.linalg.norm(t_c))
    size_m = float(np.linalg.norm(scenario.target.spacecraft.body_size_m))
    f_px = float(min(cam.K[0, 0], cam.K[1, 1]))
    return {"t_c": t_c, "range_m": rng, "size_px": f_px * size_m / max(rng, 1e-9), "camera": cam}


def check_initial_geometry(scenario, camera=None) -> None:
    """The target must be outside the servicer, in front of the camera, inside its field of
    view and large enough in the image for lines to be measured at the start."""
    g = initial_geometry(scenario, camera)
    t_c, rng, cam = g["t_c"], g["range_m"], g["camera"]
    if cam.width < MIN_CAMERA_PX or cam.height < MIN_CAMERA_PX:
        raise InputError(
            f"camera of {cam.width}x{cam.height} px is too small to measure lines (minimum "
            f"{MIN_CAMERA_PX} px per side)"
        )
    clear = 0.5 * (
        float(np.linalg.norm(scenario.servicer.spacecraft.body_size_m))
        + float(np.linalg.norm(scenario.target.spacecraft.body_size_m))
    )
    if rng < clear:
        raise InputError(
            f"target.roe_m puts the target {rng:.2f} m from the servicer at t0, inside the two "
            f"bodies' extent ({clear:.2f} m)"
        )
    if t_c[2] <= 0.0:
        raise InputError(
            f"target.roe_m and camera.boresight_rtn put the target behind the camera at t0 "
            f"(t_c = {np.round(t_c, 3).tolist()} m, boresight component <= 0)"
        )
    u = cam.K[0, 0] * t_c[0] / t_c[2] + cam.K[0, 2]
    v = cam.K[1, 1] * t_c[1] / t_c[2] + cam.K[1, 2]
    if not (0.0 <= u < cam.width and 0.0 <= v < cam.height):
        raise InputError(
            f"target at t0 is outside the camera's field of view (projects to u, v = {u:.0f}, "
            f"{v:.0f} px in a {cam.width}x{cam.height} image; t_c = "
            f"{np.round(t_c, 3).tolist()} m)"
        )
    min_len = scenario.measurements.min_length_px
    if g["size_px"] < max(min_len, 2.0):
        raise InputError(
            f"target at {rng:.1f} m spans ~{g['size_px']:.1f} px in the image, less than "
            f"measurements.min_length_px = {min_len:g}: no line can be measured"
        )


def check_run(scenario, seed=None) -> int | None:
    """Everything `run_scenario` checks before computing: seed, size, initial geometry."""
    seed = check_seed(seed)
    check_scenario_size(scenario.duration_s, scenario.step_s)
    check_initial_geometry(scenario)
    return seed


# ---------------------------------------------------------------------------------------------
# filter inputs (the Python API: predict / update_lines / initialize_state)
def check_predict(state, geom, dt) -> float:
    """dt finite, >= 0 and bounded; state and geometry finite."""
    dt = check_number(dt, "propagation step dt", ge=0.0)
    if dt > MAX_PREDICT_DT_S:
        raise InputError(
            f"propagation step dt = {dt:g} s exceeds the maximum {MAX_PREDICT_DT_S:g} s "
            "(propagate in shorter steps)"
        )
    omega = np.asarray(state.omega_t, float)
    w = math.sqrt(float(omega @ omega)) if omega.shape == (3,) else 0.0
    if w * dt > MAX_PREDICT_ROTATION_RAD:
        raise InputError(
            f"propagation step dt = {dt:g} s at |omega| = {w:.3g} rad/s spans {w * dt:.3g} rad, "
            f"more than {MAX_PREDICT_ROTATION_RAD:g} rad (propagate in shorter steps)"
        )
    check_state(state)
    check_geometry(geom)
    return dt


def _all_finite_with_shapes(items) -> bool:
    """Fast path of the per-step checks (~5 us): every (array, shape) has its shape and the sum
    of all entries is finite (a NaN or inf anywhere makes it NaN or inf)."""
    total = 0.0
    for arr, shape in items:
        if not isinstance(arr, np.ndarray) or arr.shape != shape:
            return False
        total += float(arr.sum())
    return math.isfinite(total)


def check_state(state) -> None:
    """A FilterState with finite entries of the right shapes and a non-negative covariance
    diagonal (called by predict and update_lines at every step: fast path first)."""
    from .errors import as_array

    n = 12 if state.inertia_l is None else 17  # 17 with the inertia states
    accel = getattr(state, "accel_rtn", None)
    n += 0 if accel is None else 3  # and 3 more with the empirical acceleration
    items = (
        (state.roe, (6,)),
        (state.q_s_t, (4,)),
        (state.omega_t, (3,)),
        (state.P, (n, n)),
    ) + (() if accel is None else ((accel, (3,)),))
    ok = _all_finite_with_shapes(items) and math.isfinite(float(state.t))
    if not ok:
        if not math.isfinite(float(state.t)):
            raise InputError(f"filter state time must be finite, got {state.t}")
        names = ("roe", "q_s_t", "omega_t", "P", "accel_rtn")[: len(items)]
        for (arr, shape), name in zip(items, names, strict=True):
            as_array(arr, shape, f"state.{name}")
    if state.P.diagonal().min() < 0:
        raise InputError("state.P has negative variances on its diagonal")
    if not (math.isfinite(state.a_ref) and state.a_ref > 0):
        raise InputError(f"state.a_ref must be finite and > 0, got {state.a_ref}")


def check_geometry(geom) -> None:
    """A ServicerGeometry with finite rotation matrices and vectors of the right shapes;
    checked once per object (it is frozen), fast path first."""
    from .errors import as_array

    memo = getattr(geom, "__dict__", None)
    if memo is not None and memo.get("_validated"):
        return
    names = ("R_c_rtn", "R_c_s", "r_cam_s", "omega_s")
    items = [
        (getattr(geom, n), s) for n, s in zip(names, ((3, 3), (3, 3), (3,), (3,)), strict=True)
    ]
    if not _all_finite_with_shapes(items):
        for (arr, shape), name in zip(items, names, strict=True):
            as_array(arr, shape, f"geom.{name}")
    if memo is not None:  # geom.chief validates itself (KeplerianElements)
        memo["_validated"] = True


def check_lines(meas) -> None:
    """LineMeasurements whose arrays agree on the number of lines K and are finite (variances
    > 0, inf marking a degenerate line); fast path first."""
    from .errors import as_array

    k = len(meas.normals_c)
    names = ("normals_c", "model_p1_t", "model_p2_t", "basis_c", "length_px")
    shapes = ((k, 3), (k, 3), (k, 3), (k, 2, 3), (k,))
    items = [(getattr(meas, n), sh) for n, sh in zip(names, shapes, strict=True)]
    if not _all_finite_with_shapes(items):
        for (arr, shape), name in zip(items, names, strict=True):
            arr = np.asarray(arr)
            if arr.shape != shape:
                raise InputError(
                    f"meas.{name} has shape {arr.shape} for {k} lines (expected {shape}): the "
                    "end-points must match the line count"
                )
            as_array(arr, shape, f"meas.{name}")
    var = np.asarray(meas.variances, float)
    if var.shape != (k, 2):
        raise InputError(f"meas.variances has shape {var.shape} for {k} lines (expected {(k, 2)})")
    if k and not var.min() > 0:  # NaN fails too
        raise InputError("meas.variances must be > 0 (inf marks a degenerate line), no NaN")
    if np.shape(meas.edge_index) != (k,):
        raise InputError(f"meas.edge_index must have shape ({k},)")


def check_initial_pose(t, t_c) -> None:
    """initialize_state: a finite time and a target in front of the camera."""
    check_number(t, "t")
    t_c = np.asarray(t_c, float)
    if t_c.shape == (3,) and np.all(np.isfinite(t_c)) and t_c[2] <= 0:
        raise InputError(
            f"t_c = {t_c.tolist()} m puts the target behind the camera (t_c[2] must be > 0)"
        )


# ---------------------------------------------------------------------------------------------
# images
def check_image_complete(path) -> None:
    """A JPEG must end with its end-of-image marker and a PNG with its IEND chunk: OpenCV
    decodes a truncated file as if it were whole (the missing rows grey), which would be
    processed as a real image."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".jpg", ".jpeg", ".png"):
        return
    size = p.stat().st_size
    with p.open("rb") as f:
        f.seek(max(0, size - 1024))
        tail = f.read()
    if suffix == ".png":
        ok = b"IEND" in tail[-16:]
    else:
        ok = b"\xff\xd9" in tail.rstrip(b"\x00\r\n ")[-2:]
    if not ok:
        raise InputError(f"image file {p} is truncated (no end-of-image marker)")


# ---------------------------------------------------------------------------------------------
# cameras
def check_pixel_count(value, name: str) -> int:
    """An image size in pixels: a positive integer (an integral float such as 752.0 too; 752.7
    is refused, not truncated)."""
    if isinstance(value, numbers.Real) and not isinstance(value, numbers.Integral | bool):
        if not math.isfinite(float(value)) or float(value) != int(value):
            raise InputError(f"{name} must be a whole number of pixels, got {value!r}")
        value = int(value)
    return check_int(value, name, ge=1)


def _numbers(value, shape: tuple, name: str) -> None:
    from .errors import as_array

    if isinstance(value, str | bytes | dict) or (
        isinstance(value, list | tuple) and any(isinstance(x, str | bytes | bool) for x in value)
    ):
        raise InputError(f"{name} must be numeric with shape {shape}, got {value!r}")
    try:
        as_array(value, shape, name)
    except InputError as exc:
        raise InputError(f"{name} must be numeric with shape {shape}: {exc}") from None


def check_camera_dict(d: dict, source: str) -> None:
    """Type and shape of every explicit camera field, named (`source.field`), before any
    arithmetic on it."""
    for key in ("width", "height"):
        if key in d:
            check_pixel_count(d[key], f"{source}.{key}")
    if "K" in d:
        _numbers(d["K"], (3, 3), f"{source}.K")
    if "focal_length_m" in d:
        check_number(d["focal_length_m"], f"{source}.focal_length_m", gt=0.0)
    if "pixel_pitch_m" in d:
        v = d["pixel_pitch_m"]
        if isinstance(v, list | tuple):
            _numbers(v, (2,), f"{source}.pixel_pitch_m")
        else:
            check_number(v, f"{source}.pixel_pitch_m", gt=0.0)
    if d.get("principal_point_px") is not None:
        _numbers(d["principal_point_px"], (2,), f"{source}.principal_point_px")
    for key in ("dist_opencv_k1_k2_p1_p2_k3", "dist"):
        if key in d:
            _numbers(d[key], (5,), f"{source}.{key}")
    if "name" in d and not isinstance(d["name"], str):
        raise InputError(f"{source}.name must be a string, got {d['name']!r}")


def check_inertia_tensor(J, name: str, error: type[InputError] = InputError) -> np.ndarray:
    """A rigid body's inertia tensor (3, 3): symmetric, positive definite and with principal
    moments obeying the triangle inequality I1 + I2 >= I3; raises `error` naming `name`."""
    J = np.asarray(J, dtype=float)
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(np.abs(J).max(), 1e-300)):
        raise error(f"{name} must be symmetric, got {J.tolist()}")
    ev = np.linalg.eigvalsh(J)
    if ev[0] <= 0.0:
        raise error(f"{name} must be positive definite, got eigenvalues {ev.tolist()}")
    if ev[0] + ev[1] < ev[2] * (1.0 - 1e-9):
        raise error(
            f"{name} violates the triangle inequality I1 + I2 >= I3 of a rigid body "
            f"(principal moments {ev.tolist()})"
        )
    return J
