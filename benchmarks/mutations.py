"""Mutation testing of the filter and the evaluation: does the test suite catch a filter that lies?

Applies each semantic mutation of a fixed list (a deliberate bug: a noise term scaled, a matrix
transposed, a sign flipped, a threshold moved) to a temporary copy of `src/`, runs the tests
relevant to it against that copy (PYTHONPATH first, so the installed package is shadowed;
checked), and reports which mutations the suite CATCHES (some test fails) and which it MISSES.
The unmutated copy must pass the same tests first, else the report is meaningless and the
script stops. Run before a release, not in every CI (it takes minutes):

    PYTHONPATH=src .venv/bin/python benchmarks/mutations.py [--only NAME ...] [--list]
        [--json out.json]

Prints a Markdown table: mutation, file, caught/missed, the failing tests. Exit code 1 when a
mutation is missed or stale (its text no longer occurs in the source: update the list).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

NAV = "navigation/mekf.py"
DYN = "navigation/dynamics.py"
CONSISTENCY = "tests/test_consistency.py"
NOISE = "tests/test_noise_models.py"
NAV_MATH = "tests/test_navigation_math.py"
INERTIA = "tests/test_inertia.py"
COV = "tests/test_covariance_propagation.py"
JAC = "tests/test_jacobians.py"


@dataclass(frozen=True)
class Mutation:
    """`edits`: (file under src/spacepose, old text, new text); every occurrence of `old` is
    replaced and there must be at least one. `tests`: pytest arguments run against it."""

    name: str
    description: str
    edits: tuple
    tests: tuple
    origin: str = "own"
    extra: dict = field(default_factory=dict)


MUTATIONS = (
    # ---- the four of issue 15 -----------------------------------------------------------------
    Mutation(
        "joseph_noise_x0.25",
        "Joseph update: measurement-noise term K r K^T x 0.25 (filter ~2x over-confident)",
        (
            (
                NAV,
                "P = A @ P @ A.T + var[j] * np.outer(Kg, Kg)",
                "P = A @ P @ A.T + 0.25 * var[j] * np.outer(Kg, Kg)",
            ),
        ),
        (CONSISTENCY,),
        "issue 15",
    ),
    Mutation(
        "translational_noise_x0.1",
        "translational process noise Q_roe x 0.1",
        ((DYN, "Q = 0.5 * accel_psd * dt *", "Q = 0.05 * accel_psd * dt *"),),
        (NOISE, CONSISTENCY),
        "issue 15",
    ),
    Mutation(
        "translational_noise_transposed",
        "translational process noise propagated with Phi^T Q Phi instead of Phi Q Phi^T",
        ((DYN, "Phi_roe @ G0 @ G0.T @ Phi_roe.T", "Phi_roe.T @ G0 @ G0.T @ Phi_roe"),),
        (NOISE, CONSISTENCY),
        "issue 15",
    ),
    Mutation(
        "camera_mounting_transposed",
        "camera mounting R_c_s transposed and lever arm r_cam_s negated, consistently in the "
        "filter (pose, Jacobian, covariances, initialiser)",
        (
            (NAV, "geom.R_c_s @ geom.r_cam_s", "geom.R_c_s.T @ (-geom.r_cam_s)"),
            (NAV, "geom.R_c_s @ dcm_from_quat", "geom.R_c_s.T @ dcm_from_quat"),
            (NAV, "R_s_c = geom.R_c_s.T", "R_s_c = geom.R_c_s"),
        ),
        (NOISE, CONSISTENCY, NAV_MATH),
        "issue 15",
    ),
    Mutation(
        "speed_score_degrees",
        "SPEED score with the rotation angle in degrees instead of radians",
        (
            (
                "vision/evaluate.py",
                "    e_q = 2.0 * float(np.arccos(min(abs(float(q1 @ q2)), 1.0)))",
                "    e_q = np.rad2deg(2.0 * float(np.arccos(min(abs(float(q1 @ q2)), 1.0))))",
            ),
        ),
        ("tests/test_speed_score.py", "tests/test_vision_speed_score.py"),
        "issue 15",
    ),
    Mutation(
        "success_thresholds_x10",
        "init-eval success thresholds x 10 (100 deg, 50 % of the range)",
        (
            ("vision/evaluate.py", "SUCCESS_ROTATION_DEG = 10.0", "SUCCESS_ROTATION_DEG = 100.0"),
            (
                "vision/evaluate.py",
                "SUCCESS_TRANSLATION_FRACTION = 0.05",
                "SUCCESS_TRANSLATION_FRACTION = 0.5",
            ),
        ),
        ("tests/test_speed_score.py",),
        "issue 15",
    ),
    # ---- filter ---------------------------------------------------------------------------------
    Mutation(
        "joseph_noise_x4",
        "Joseph update: measurement-noise term x 4 (filter ~2x pessimistic)",
        (
            (
                NAV,
                "P = A @ P @ A.T + var[j] * np.outer(Kg, Kg)",
                "P = A @ P @ A.T + 4.0 * var[j] * np.outer(Kg, Kg)",
            ),
        ),
        (CONSISTENCY,),
    ),
    Mutation(
        "gain_variance_x0.25",
        "innovation variance of the gain with r x 0.25 (suboptimal gain, wrong NIS)",
        ((NAV, "S = h @ Ph + var[j]", "S = h @ Ph + 0.25 * var[j]"),),
        (CONSISTENCY,),
    ),
    Mutation(
        "attitude_process_noise_x0.1",
        "angular-acceleration PSD x 0.1 in predict",
        ((NAV, "state.omega_t, dt, alpha**2)", "state.omega_t, dt, 0.1 * alpha**2)"),),
        (CONSISTENCY,),
    ),
    Mutation(
        "attitude_noise_cross_term_dropped",
        "attitude process noise without its attitude/rate cross-covariance",
        ((DYN, 'Q[:3, 3:] = alpha_psd * np.einsum("n,nij->ij", wts, Phi12)', "Q[:3, 3:] = 0.0"),),
        (NAV_MATH, CONSISTENCY),
    ),
    Mutation(
        "attitude_stm_sign",
        "attitude STM Phi11 = exp(+[w x] dt) instead of exp(-[w x] dt)",
        (
            (
                DYN,
                "Phi[:3, :3] = eye - c1[0] * W + c2[0] * W2",
                "Phi[:3, :3] = eye + c1[0] * W + c2[0] * W2",
            ),
        ),
        (NAV_MATH, CONSISTENCY, COV, JAC),
    ),
    Mutation(
        "pose_attitude_correlation_dropped",
        "covariance prediction drops the ROE/attitude cross-covariance",
        (
            (
                NAV,
                "P_new = Phi @ state.P @ Phi.T + Q",
                "P_new = Phi @ state.P @ Phi.T + Q; P_new[:6, 6:] = 0.0; P_new[6:, :6] = 0.0",
            ),
        ),
        (CONSISTENCY, COV, JAC),
    ),
    Mutation(
        "initial_covariance_map_transposed",
        "initialiser maps the RTN covariance with M^-T P M^-1 instead of M^-1 P M^-T",
        ((NAV, "P[:6, :6] = Minv @ P_rtn @ Minv.T", "P[:6, :6] = Minv.T @ P_rtn @ Minv"),),
        (NAV_MATH, NOISE, CONSISTENCY),
    ),
    Mutation(
        "pose_covariance_not_rotated",
        "6x6 pose covariance: attitude block left in target axes (not rotated to camera axes)",
        ((NAV, "J[3:, 6:9] = R_c_t", "J[3:, 6:9] = np.eye(3)"),),
        (NAV_MATH, NOISE, CONSISTENCY, JAC),
    ),
    Mutation(
        "nis_denominator",
        "recorded NIS divides by S + r instead of S",
        ((NAV, "stats.nis.append(nu * nu / S)", "stats.nis.append(nu * nu / (S + var[j]))"),),
        (CONSISTENCY,),
    ),
    Mutation(
        "gate_10x_tighter",
        "innovation gate at 1/10 of its chi-square threshold",
        ((NAV, "if not d2 <= 2.0 * gate2:", "if not d2 <= 0.02 * gate2:"),),
        (CONSISTENCY, NAV_MATH),
    ),
    Mutation(
        "servicer_rate_sign",
        "inertial rate model turns the servicer the wrong way (exp(+w_s dt))",
        ((NAV, "quat_from_rotvec(-geom.omega_s * dt)", "quat_from_rotvec(geom.omega_s * dt)"),),
        (NAV_MATH, CONSISTENCY),
    ),
    # ---- evaluation -----------------------------------------------------------------------------
    Mutation(
        "nees_bounds_one_sided",
        "Monte Carlo NEES bounds from the (1-p, p) quantiles instead of ((1-p)/2, (1+p)/2)",
        (("analysis/montecarlo.py", "a = (1 - p) / 2", "a = 1 - p"),),
        ("tests/test_campaign.py::test_nees_bounds",),
    ),
    Mutation(
        "prior_nees_rotation_sign",
        "campaign prior NEES with the estimate-minus-truth rotation (sign of the attitude half)",
        (
            (
                "analysis/campaign.py",
                "-attitude_error_euler(q, self.truth.q_c_t[k])",
                "attitude_error_euler(q, self.truth.q_c_t[k])",
            ),
        ),
        (f"{CONSISTENCY}::test_full_force_short_run_pose_nees_is_inside_two_sided_bounds", COV),
    ),
    Mutation(
        "pose_error_sign",
        "E_T = t_est - t_true instead of t_true - t_est",
        (
            (
                "analysis/errors.py",
                "return np.asarray(t_true) - np.asarray(t_est)",
                "return np.asarray(t_est) - np.asarray(t_true)",
            ),
        ),
        ("tests/test_error_metrics.py",),
    ),
    Mutation(
        "within_3sigma_as_9sigma",
        "fraction inside 3-sigma counted inside 9-sigma",
        (("analysis/errors.py", "np.abs(e) <= k * sigma", "np.abs(e) <= 3 * k * sigma"),),
        ("tests/test_error_metrics.py",),
    ),
    Mutation(
        "refinement_rotation_sign",
        "association refinement applies the rotation correction with the wrong sign",
        (
            (
                "vision/tracking.py",
                "Rk = rot_exp(delta[3:]) @ Rk",
                "Rk = rot_exp(-delta[3:]) @ Rk",
            ),
        ),
        ("tests/test_tracking_refine.py",),
    ),
    Mutation(
        "vision_pose_jacobian_lever_sign",
        "the vision pose Jacobian d(X_c)/d(dw) with the wrong sign on one lever-arm term",
        (
            (
                "camera.py",
                "J[..., 0, 4], J[..., 0, 5] = lz, -ly",
                "J[..., 0, 4], J[..., 0, 5] = -lz, -ly",
            ),
        ),
        (JAC,),
    ),
    Mutation(
        "resume_trusts_non_records",
        "campaign resume accepts a run file that is JSON but not a record",
        (
            (
                "analysis/campaign.py",
                "    if not isinstance(rec, dict):\n        return None",
                "    if False:\n        return None",
            ),
        ),
        ("tests/test_campaign_resume.py",),
    ),
    # ---- inertia estimation and adaptive noise (issue 11) -------------------------------------
    Mutation(
        "inertia_parameter_jacobian_sign",
        "d(dw/dt)/d(inertia) with the wrong sign in the augmented transition matrix",
        ((DYN, "    return -np.linalg.solve(J, cols.T)", "    return np.linalg.solve(J, cols.T)"),),
        (INERTIA, JAC),
    ),
    Mutation(
        "noise_sensitivity_not_updated",
        "the adaptive noise's dP/dlambda not carried through the scalar updates",
        (
            (
                "navigation/adaptive.py",
                "        dP -= np.einsum(",
                "        dP -= 0.0 * np.einsum(",
            ),
        ),
        (INERTIA,),
    ),
    Mutation(
        "consider_states_updated",
        "the inertia states updated on a principal-axis spin (no Schmidt consider gain)",
        ((NAV, "                Kg[consider] = 0.0", "                Kg[consider] *= 1.0"),),
        (INERTIA,),
    ),
)


def _copy_tree(dst: Path) -> Path:
    shutil.copytree(
        ROOT / "src", dst / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info")
    )
    return dst / "src"


def _apply(src: Path, edits) -> str | None:
    """Apply the edits in place; an error message when an edit's text is not found (stale)."""
    for rel, old, new in edits:
        path = src / "spacepose" / rel
        text = path.read_text()
        if old not in text:
            return f"{rel}: text not found: {old!r}"
        path.write_text(text.replace(old, new))
    return None


def _pytest(src: Path, tests, timeout_s: float) -> tuple[int, list[str], str]:
    env = dict(os.environ, PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1")
    check = subprocess.run(
        [sys.executable, "-c", "import spacepose; print(spacepose.__file__)"],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    if not check.stdout.strip().startswith(str(src)):
        raise RuntimeError(
            f"the copy does not shadow the installed package: {check.stdout}{check.stderr}"
        )
    cmd = [sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider", *tests]
    try:
        r = subprocess.run(
            cmd, env=env, capture_output=True, text=True, cwd=ROOT, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return -1, [], "timeout"
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", r.stdout, flags=re.M)
    tail = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr.strip()[-200:]
    return r.returncode, failed, tail


def run(mutations, timeout_s: float = 900.0, progress=print) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="spacepose-mut-") as tmp:
        base = _copy_tree(Path(tmp) / "baseline")
        all_tests = sorted({t for m in mutations for t in m.tests})
        t0 = time.perf_counter()
        code, failed, tail = _pytest(base, all_tests, timeout_s)
        if code != 0:
            raise SystemExit(f"the unmutated tree fails the tests ({tail}): {failed}")
        progress(f"baseline: {len(all_tests)} test targets pass ({time.perf_counter() - t0:.0f} s)")
        for m in mutations:
            d = Path(tmp) / m.name
            src = _copy_tree(d)
            err = _apply(src, m.edits)
            t0 = time.perf_counter()
            if err:
                status, failed, tail = "stale", [], err
            else:
                code, failed, tail = _pytest(src, m.tests, timeout_s)
                status = "caught" if code not in (0, -1) else ("missed" if code == 0 else "timeout")
            row = {
                "name": m.name,
                "origin": m.origin,
                "description": m.description,
                "files": sorted({e[0] for e in m.edits}),
                "status": status,
                "failed": failed,
                "detail": tail,
                "seconds": round(time.perf_counter() - t0, 1),
            }
            rows.append(row)
            progress(f"{m.name}: {status} {failed[:1]} ({row['seconds']} s)")
            shutil.rmtree(d, ignore_errors=True)
    return rows


def _by(failed: list[str], most: int = 3) -> str:
    """Failing tests as `file::test` (parametrisations counted), at most `most` of them."""
    names: dict[str, int] = {}
    for f in failed:
        key = re.sub(r"\[.*\]$", "", f.split("/")[-1])
        names[key] = names.get(key, 0) + 1
    items = [f"`{k}`" + (f" (x{n})" if n > 1 else "") for k, n in names.items()]
    more = f" +{len(items) - most} more" if len(items) > most else ""
    return ", ".join(items[:most]) + more


def markdown(rows: list[dict]) -> str:
    n_caught = sum(r["status"] == "caught" for r in rows)
    out = [
        f"{n_caught} of {len(rows)} mutations caught (failing tests of the targets run).",
        "",
        "| # | mutation | origin | file | result | caught by | s |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(rows, 1):
        by = _by(r["failed"]) or ("-" if r["status"] == "missed" else r["detail"])
        out.append(
            f"| {i} | {r['description']} | {r['origin']} | {', '.join(r['files'])} | "
            f"**{r['status']}** | {by} | {r['seconds']:.0f} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="names of the mutations to run (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--json", help="also write the rows as JSON to this file")
    ap.add_argument("--from-json", help="only print the table of a JSON written by --json")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run")
    a = ap.parse_args(argv)
    if a.from_json:
        print(markdown(json.loads(Path(a.from_json).read_text())))
        return 0
    muts = [m for m in MUTATIONS if not a.only or m.name in a.only]
    unknown = set(a.only or ()) - {m.name for m in MUTATIONS}
    if unknown:
        ap.error(f"unknown mutation(s): {sorted(unknown)}")
    if a.list:
        for m in MUTATIONS:
            print(f"{m.name:36s} {m.description}")
        return 0
    rows = run(muts, a.timeout, progress=lambda s: print(s, file=sys.stderr, flush=True))
    print(markdown(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0 if all(r["status"] == "caught" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
