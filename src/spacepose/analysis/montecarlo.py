"""Monte Carlo campaign: error statistics across runs and filter consistency (NEES).

Each run i uses the measurement-noise seed ``measurements.seed + i`` AND its own a-priori
error: position, attitude, velocity and angular-velocity errors drawn per camera axis from
N(0, sigma^2) with sigma = the scenario's ``filter.*_error`` magnitudes (Table 3: 0.1 m,
[1, 1, 10] deg, 1 m/s, 0.6 deg/s), i.e. from the filter's own initial covariance, with the
generator ``numpy.random.default_rng([seed, 0x5EED])`` (reproducible, recorded in the run file).

Consistency: the normalised estimation error squared of the 6-D pose error
``e = [E_T, rotation error]`` (camera axes), averaged over the N runs at each time (ANEES),
against its two-sided 95 % chi-square bounds ``chi2.ppf([0.025, 0.975], 6 N) / N``. Two
versions are computed (``campaign.run_job``):

- ``prior_full``: the full 6x6 covariance (``navigation.mekf.pose_covariance_camera``) of the
  *predicted* pose at each measurement time, before the update (the run loop does not expose
  the posterior covariance; the prior is the textbook quantity for a filter-consistency test
  as well);
- ``posterior_diag``: the posterior pose error against the per-axis 1-sigma of ``FilterRun``
  (diagonal only: position-attitude and inter-axis correlations ignored, so it is only
  approximately chi-square with 6 dof).

Outputs in ``out_dir``: ``montecarlo.csv`` (one row per run), ``montecarlo.json`` (aggregate),
``montecarlo.md`` and ``montecarlo_nees.png`` / ``montecarlo_position.png`` /
``montecarlo_attitude.png``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io_atomic import staged_files
from .campaign import CONVERGED_RMS_M, Job, _plain, load_series, run_campaign, track_outcome

DRAW_KEY = 0x5EED
AXES = ("c1", "c2", "c3")


def initial_sigmas(scenario) -> dict:
    """1-sigma of the a-priori errors = the scenario's magnitudes (floored as InitialErrors)."""
    from .run import InitialErrors

    f = scenario.filter
    fl = InitialErrors().sigma_floor
    return {
        "position_m": np.maximum(np.abs(f.position_error_m), fl[0]).tolist(),
        "attitude_deg": np.maximum(np.abs(f.attitude_error_deg), fl[1]).tolist(),
        "velocity_m_s": np.maximum(np.abs(f.velocity_error_m_s), fl[2]).tolist(),
        "omega_deg_s": np.maximum(np.abs(f.omega_error_deg_s), fl[3]).tolist(),
    }


def draw_initial_errors(scenario, seed: int, inertia: bool = False) -> dict:
    """Signed a-priori errors of run `seed`: Gaussian with the filter's initial sigmas. With
    `inertia`, also the error of the inertia prior ("inertia_x": [dl1, dl2, theta (rad)],
    drawn from the prior covariance of `filter.inertia_ratio_sigma` / `inertia_axes_sigma_deg`
    about the truth's inertia; see `drawn_inertia_prior`)."""
    rng = np.random.default_rng([int(seed), DRAW_KEY])
    out = {
        k: (rng.normal(size=3) * np.asarray(s)).tolist()
        for k, s in initial_sigmas(scenario).items()
    }
    if inertia:
        P = _truth_prior(scenario).mean_and_covariance()[2]
        out["inertia_x"] = (np.linalg.cholesky(P) @ rng.normal(size=5)).tolist()
    return out


def _truth_prior(scenario):
    from ..navigation.inertia import InertiaPrior

    f = scenario.filter
    J = scenario.target.spacecraft.inertia
    return InertiaPrior(
        tuple(map(tuple, J)),
        ratio_sigma=f.inertia_ratio_sigma,
        axes_sigma_rad=float(np.deg2rad(f.inertia_axes_sigma_deg)),
        source="truth perturbed by a draw from the prior covariance (Monte Carlo)",
    )


def drawn_inertia_prior(scenario, inertia_x):
    """The inertia prior of a Monte Carlo run: the truth's tensor moved by the drawn error
    `inertia_x` (5,), with the scenario's prior sigmas: a prior whose error is distributed as
    its own covariance says (the consistency test's premise), like the initial state's."""
    from dataclasses import replace

    from ..navigation.inertia import apply_inertia_error, inertia_tensor, params_from_inertia

    base = _truth_prior(scenario)
    l, q = params_from_inertia(base.inertia)
    J = inertia_tensor(*apply_inertia_error(l, q, np.asarray(inertia_x, float)))
    return replace(base, inertia=tuple(map(tuple, J)))


def montecarlo_jobs(
    scenario="roe3",
    seeds: int = 20,
    window_s: float = 1000.0,
    overrides: dict | None = None,
    draw_initial: bool = True,
    draw_inertia: bool = False,
) -> list[Job]:
    from ..simulation.scenario import Scenario, load_scenario, with_overrides

    if isinstance(seeds, bool) or not isinstance(seeds, int | np.integer) or seeds < 1:
        raise InputError(f"seeds must be an integer >= 1, got {seeds!r}")
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    overrides = dict(overrides or {})
    eff = with_overrides(base, overrides) if overrides else base
    jobs = []
    for i in range(int(seeds)):
        seed = eff.measurements.seed + i
        jobs.append(
            Job(
                run_id=f"mc_seed{seed}",
                overrides=overrides,
                seed=seed,
                scenario=base,
                window_s=window_s,
                initial_errors=(
                    draw_initial_errors(eff, seed, draw_inertia) if draw_initial else None
                ),
                series=True,
                meta={"kind": "montecarlo", "index": i},
            )
        )
    return jobs


def nees_bounds(n_runs: int, dof: int = 6, p: float = 0.95) -> tuple[float, float]:
    """Two-sided `p` chi-square bounds of the N-run average NEES of a `dof`-dimensional error."""
    from scipy.stats import chi2

    a = (1 - p) / 2
    lo, hi = chi2.ppf([a, 1 - a], dof * n_runs) / n_runs
    return float(lo), float(hi)


def _stack(series: list[dict], tkey: str, vkey: str):
    """Common time grid of all runs and the (runs, times) matrix of `vkey`."""
    grids = [s[tkey] for s in series]
    t = grids[0]
    for g in grids[1:]:
        t = np.intersect1d(t, g)
    rows = []
    for s in series:
        idx = np.searchsorted(s[tkey], t)
        rows.append(np.asarray(s[vkey], float)[idx])
    return t, np.vstack(rows)


def _inside(a, lo, hi) -> float:
    a = np.asarray(a)
    ok = np.isfinite(a)
    return float(np.mean((a[ok] >= lo) & (a[ok] <= hi))) if ok.any() else float("nan")


def consistency(out_dir, records: list[dict], window_s: float) -> dict:
    """ANEES time series and statistics over the runs that finished numerically."""
    ok = [r for r in records if r["status"] == "ok"]
    if not ok:
        return {"n_runs": 0}
    series = [load_series(out_dir, r["run_id"]) for r in ok]
    n = len(ok)
    res = {"n_runs": n, "series": {}}
    for name, tkey, vkey, dof in (
        ("prior_full_6d", "t_prior_s", "nees_prior_full", 6),
        ("prior_full_position_3d", "t_prior_s", "nees_prior_pos", 3),
        ("prior_full_attitude_3d", "t_prior_s", "nees_prior_att", 3),
        ("posterior_diag_6d", "t_s", "nees_post_diag", 6),
    ):
        t, m = _stack(series, tkey, vkey)
        if t.size == 0:
            continue
        with np.errstate(all="ignore"):
            anees = np.nanmean(m, axis=0)
        lo, hi = nees_bounds(n, dof)
        ss = t >= t[-1] - window_s
        res[name] = {
            "dof": dof,
            "bounds_95": [lo, hi],
            "anees_mean_ss": float(np.nanmean(anees[ss])),
            "anees_median_ss": float(np.nanmedian(anees[ss])),
            "anees_mean_all": float(np.nanmean(anees)),
            "fraction_inside_ss": _inside(anees[ss], lo, hi),
            "fraction_above_ss": float(np.mean(anees[ss] > hi)),
            "fraction_below_ss": float(np.mean(anees[ss] < lo)),
            "fraction_inside_all": _inside(anees, lo, hi),
        }
        res["series"][name] = (t, anees)
    return res


def _ttc_stats(records) -> dict:
    """Median, 95th percentile and max of the time to converge (s) over the converged runs
    (`analysis.run.converge_time`)."""
    v = [(r.get("track") or {}).get("time_to_converge_s") for r in records if r.get("converged")]
    v = np.array([x for x in v if x is not None], float)
    if not v.size:
        return {"n": 0, "median": None, "p95": None, "max": None}
    return {
        "n": int(v.size),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def _agg(records, key) -> dict:
    means = np.array([r[key]["mean"] for r in records], float)
    stds = np.array([r[key]["std"] for r in records], float)
    rms = np.array([r[key]["rms_3d"] for r in records], float)
    return {
        "mean_of_means": means.mean(axis=0).tolist(),
        "sd_of_means": (means.std(axis=0, ddof=1) if len(means) > 1 else np.zeros(3)).tolist(),
        "rms_of_stds": np.sqrt((stds**2).mean(axis=0)).tolist(),
        "pooled_rms_per_axis": np.sqrt((means**2 + stds**2).mean(axis=0)).tolist(),
        "rms_3d": {
            "mean": float(rms.mean()),
            "median": float(np.median(rms)),
            "p95": float(np.percentile(rms, 95)),
            "max": float(rms.max()),
        },
    }


RUN_COLUMNS = (
    ["run_id", "seed", "status", "converged"]
    + [f"init_pos_{a}_m" for a in AXES]
    + [f"init_att_{a}_deg" for a in AXES]
    + [f"init_vel_{a}_m_s" for a in AXES]
    + [f"init_omega_{a}_deg_s" for a in AXES]
    + [f"et_mean_{a}_m" for a in AXES]
    + [f"et_std_{a}_m" for a in AXES]
    + ["et_rms_3d_m"]
    + [f"er_mean_{a}_deg" for a in AXES]
    + [f"er_std_{a}_deg" for a in AXES]
    + ["er_rms_3d_deg", "nees_prior_full_ss", "nees_post_diag_ss", "within_3sigma_pos"]
    + ["within_3sigma_att", "runtime_s"]
)


def _num(v):
    return float("nan") if v is None else float(v)


def _run_row(r) -> list:
    ie = r["job"]["initial_errors"] or {}
    row = [r["run_id"], r["seed"], r["status"], int(bool(r.get("converged")))]
    for k in ("position_m", "attitude_deg", "velocity_m_s", "omega_deg_s"):
        row += [_num(v) for v in ie.get(k, [None] * 3)]
    for key in ("position_error_m", "attitude_error_deg"):
        d = r.get(key) or {"mean": [None] * 3, "std": [None] * 3, "rms_3d": None}
        row += [_num(v) for v in d["mean"]] + [_num(v) for v in d["std"]] + [_num(d["rms_3d"])]
    nees = r.get("nees") or {}
    w3 = r.get("within_3sigma") or {}
    row += [
        _num((nees.get("prior_full_6d") or {}).get("mean_ss")),
        _num((nees.get("posterior_diag_6d") or {}).get("mean_ss")),
        _num(w3.get("position")),
        _num(w3.get("attitude")),
        _num(r["runtime_s"].get("total")),
    ]
    return row


_NEES_LABELS = {
    "prior_full_6d": "prior, full 6x6",
    "posterior_diag_6d": "posterior, diagonal only",
    "prior_full_position_3d": "prior position (3 dof)",
    "prior_full_attitude_3d": "prior attitude (3 dof)",
}
_NEES_NAMES = tuple(_NEES_LABELS)


def _plots(out: Path, conv: list[dict], cons: dict, cons_all: dict, window_s) -> list[str]:
    """NEES-vs-time with bounds (converged runs; all runs dashed when some diverged) and the
    error time series of the converged runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .report import save_figure

    files = []
    n = cons.get("n_runs", 0)
    if not n:
        return files
    some_diverged = cons_all.get("n_runs", 0) > n
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True)
    panels = (
        (axes[0], ("prior_full_6d", "posterior_diag_6d"), 6),
        (axes[1], ("prior_full_position_3d",), 3),
        (axes[2], ("prior_full_attitude_3d",), 3),
    )
    for ax, names, dof in panels:
        for j, name in enumerate(names):
            if name in cons["series"]:
                t, a = cons["series"][name]
                ax.plot(t, a, lw=0.7, color=f"C{j}", label=f"ANEES {_NEES_LABELS[name]}")
            if some_diverged and name in cons_all["series"] and j == 0:
                t, a = cons_all["series"][name]
                ax.plot(t, a, lw=0.6, color="0.5", ls="--", label="same, all runs")
        lo, hi = nees_bounds(n, dof)
        ax.axhline(dof, color="k", lw=0.8, label=f"expected ({dof})")
        ax.axhline(lo, color="r", ls="--", lw=0.8, label=f"95 % bounds (N = {n})")
        ax.axhline(hi, color="r", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel("ANEES")
    t_end = max(r["duration_s"] for r in conv)
    for ax in axes:
        ax.axvspan(t_end - window_s, t_end, color="0.92", zorder=0, lw=0)
    axes[0].set_title(
        f"Average NEES over the {n} converged runs, chi-square 95 % bounds (grey: steady state)",
        fontsize=10,
    )
    axes[-1].set_xlabel("time [s]")
    files.append(save_figure(fig, out, "montecarlo_nees.png"))
    series = [load_series(out, r["run_id"]) for r in conv]
    for kind, ekey, skey, unit, scale in (
        ("position", "e_t_m", "sigma_pos_m", "m", 1.0),
        ("attitude", "e_r_rad", "sigma_att_rad", "deg", np.rad2deg(1.0)),
    ):
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for i, ax in enumerate(axes):
            lim = 0.0
            for s in series:
                t = s["t_s"]
                ax.plot(t, s[ekey][:, i] * scale, lw=0.4, alpha=0.6)
                m = t >= t[-1] - window_s
                lim = max(lim, float(np.nanmax(np.abs(s[ekey][m, i]))) * scale)
            sig = np.sqrt(np.mean([s[skey][:, i] ** 2 for s in series], axis=0)) * scale
            ax.plot(series[0]["t_s"], 3 * sig, "k--", lw=0.8, label=r"$\pm 3\sigma$ (rms)")
            ax.plot(series[0]["t_s"], -3 * sig, "k--", lw=0.8)
            m = series[0]["t_s"] >= series[0]["t_s"][-1] - window_s
            lim = max(lim, 3 * float(np.nanmax(sig[m]))) * 1.5
            if np.isfinite(lim) and lim > 0:
                ax.set_ylim(-lim, lim)
            sym = "E_{T," if kind == "position" else "E_{R,"
            ax.set_ylabel(f"${sym}C_{i + 1}}}$ [{unit}]")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8, loc="upper right")
        axes[0].set_title(
            f"{kind} error of the {len(series)} converged runs (y-range fitted to the steady "
            "state)",
            fontsize=10,
        )
        axes[-1].set_xlabel("time [s]")
        f = save_figure(fig, out, f"montecarlo_{kind}.png")
        files.append(f)
    return files


@dataclass
class MonteCarloResult:
    records: list[dict]
    summary: dict
    files: dict = field(default_factory=dict)


def _nees_rows(cons: dict, label: str) -> list[str]:
    rows = []
    for name in _NEES_NAMES:
        c = cons.get(name)
        if not c:
            continue
        rows.append(
            f"| {label} | {name} | {c['dof']} | {c['bounds_95'][0]:.2f} - "
            f"{c['bounds_95'][1]:.2f} | {c['anees_mean_ss']:.2f} | {c['anees_median_ss']:.2f} | "
            f"{100 * c['fraction_inside_ss']:.0f} % | {100 * c['fraction_above_ss']:.0f} % | "
            f"{100 * c['fraction_inside_all']:.0f} % |"
        )
    return rows


def _inertia_stats(records: list[dict]) -> dict | None:
    """Across runs: the estimated ratios' error at the end, the time to be within 5 %, and the
    average NEES of the two ratios against its chi-square bounds (2 dof per run)."""
    inr = [r["inertia"] for r in records if r.get("inertia")]
    if not inr:
        return None
    err = np.abs(np.array([x["ratios_error_relative"] for x in inr], float)).max(axis=1)
    prior = np.abs(np.array([x["ratios_prior_error_relative"] for x in inr], float)).max(axis=1)
    axes = np.array([max(x["axes_error_deg"]) for x in inr], float)
    ttc = [x["time_to_5pct_s"] for x in inr]
    nees = np.array([np.nan if x.get("ratios_nees") is None else x["ratios_nees"] for x in inr])
    ok = np.isfinite(nees)
    lo, hi = nees_bounds(int(ok.sum()), 2) if ok.any() else (float("nan"),) * 2
    done = np.array([t for t in ttc if t is not None], float)
    return {
        "n_runs": len(inr),
        "prior_ratio_error_max_rel": {"median": float(np.median(prior)), "max": float(prior.max())},
        "ratio_error_max_rel": {
            "median": float(np.median(err)),
            "p95": float(np.percentile(err, 95)),
            "max": float(err.max()),
        },
        "axes_error_max_deg": {"median": float(np.median(axes)), "max": float(axes.max())},
        "within_5pct_at_end": float(np.mean(err < 0.05)),
        "time_to_5pct_s": {
            "n": int(done.size),
            "median": float(np.median(done)) if done.size else None,
            "max": float(done.max()) if done.size else None,
        },
        "ratios_anees": float(np.nanmean(nees)) if ok.any() else None,
        "ratios_anees_bounds_95": [lo, hi],
    }


def write_montecarlo_report(out_dir, records: list[dict], scenario) -> MonteCarloResult:
    """montecarlo.csv/.json/.md and figures; `scenario`: the campaign's effective scenario.
    The previous report's files are replaced together (io_atomic.staged_files).

    Error statistics and the NEES test are given over the CONVERGED runs (`position_error_m`,
    `nees`), and the NEES also over all numerically finished runs (`nees_all_runs`), in which a
    diverged run shows as a huge ANEES; the 3D rms distribution is over all runs."""
    target = Path(out_dir)
    with staged_files(target) as tmp:
        res = _write_montecarlo_report(tmp, records, scenario)
    res.files.update({k: target / res.files[k].name for k in ("csv", "json", "md")})
    return res


def _write_montecarlo_report(out: Path, records: list[dict], scenario) -> MonteCarloResult:
    scenario_name = scenario.name
    window = float(records[0]["job"]["window_s"])
    with (out / "montecarlo.csv.tmp").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(RUN_COLUMNS)
        for r in records:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in _run_row(r)])
    (out / "montecarlo.csv.tmp").replace(out / "montecarlo.csv")
    ok = [r for r in records if r["status"] == "ok"]
    conv = [r for r in ok if r.get("converged")]
    cons = consistency(out, conv, window)
    cons_all = consistency(out, ok, window)

    def rms_dist(key):
        v = np.array([_num((r.get(key) or {}).get("rms_3d")) for r in records])
        v = np.where(np.isfinite(v), v, np.inf)
        return {
            "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)),
            "max": float(v.max()),
        }

    summary = {
        "scenario": scenario_name,
        "n_runs": len(records),
        "n_ok": len(ok),
        "n_converged": len(conv),
        "converged_fraction": len(conv) / len(records),
        "diverged_runs": [r["run_id"] for r in records if not r.get("converged")],
        # of those, the ones whose filter said so (divergence monitor) and the silent ones
        "lost_runs": [r["run_id"] for r in records if (r.get("track") or {}).get("lost")],
        "not_tracking_at_end": [r["run_id"] for r in records if track_outcome(r) == "lost"],
        "silent_divergences": [r["run_id"] for r in records if track_outcome(r) == "silent"],
        "time_to_converge_s": _ttc_stats(records),
        "converged_threshold_m": CONVERGED_RMS_M,
        "steady_state_window_s": window,
        "duration_s": records[0]["duration_s"],
        "seeds": [r["seed"] for r in records],
        "initial_errors_drawn": records[0]["job"].get("initial_errors") is not None,
        "initial_sigmas": initial_sigmas(scenario),
        "position_error_m": _agg(conv, "position_error_m") if conv else None,
        "attitude_error_deg": _agg(conv, "attitude_error_deg") if conv else None,
        "rms_3d_all_runs": {
            "position_m": rms_dist("position_error_m"),
            "attitude_deg": rms_dist("attitude_error_deg"),
        },
        "within_3sigma_mean": {
            k: float(np.mean([r["within_3sigma"][k] for r in conv])) if conv else None
            for k in ("position", "attitude")
        },
        "nees": {k: v for k, v in cons.items() if k != "series"},
        "nees_all_runs": {k: v for k, v in cons_all.items() if k != "series"},
        "runtime_s_total": float(sum(r["runtime_s"]["total"] for r in records)),
        "inertia": _inertia_stats(conv),
    }
    (out / "montecarlo.json").write_text(json.dumps(_plain(summary), indent=1))
    figs = _plots(out, conv, cons, cons_all, window)
    md = [
        f"# Monte Carlo: {scenario_name}, {len(records)} runs",
        "",
        f"Each run: its own measurement-noise seed and a-priori errors drawn from the filter's "
        f"initial covariance (1-sigma: position {summary['initial_sigmas']['position_m']} m, "
        f"attitude {summary['initial_sigmas']['attitude_deg']} deg, velocity "
        f"{summary['initial_sigmas']['velocity_m_s']} m/s, rate "
        f"{summary['initial_sigmas']['omega_deg_s']} deg/s); {records[0]['duration_s']:.0f} s, "
        f"statistics over the last {window:g} s.",
        "",
        f"**{len(conv)}/{len(records)} runs converged** (3D rms position < {CONVERGED_RMS_M:g} m)"
        + (
            f"; not converged: {', '.join(summary['diverged_runs'])}"
            if summary["diverged_runs"]
            else ""
        )
        + f" ({len(records) - len(ok)} stopped by a numerical error; "
        + f"{len(summary['not_tracking_at_end'])} not tracking in the steady-state window, "
        + "which they said; "
        + f"{len(summary['silent_divergences'])} diverged silently). "
        + f"{len(summary['lost_runs'])} runs declared a track lost at some time "
        + "(re-acquired or not).",
        "",
    ]
    ttc = summary["time_to_converge_s"]
    if ttc["n"]:
        md += [
            f"- Time to converge (errors below 0.1 m and 2 deg for good, converged runs): median "
            f"{ttc['median']:.0f} s, 95th pct {ttc['p95']:.0f} s, max {ttc['max']:.0f} s.",
            "",
        ]
    ra = summary["rms_3d_all_runs"]
    md += [
        f"- 3D rms over ALL runs: position median {ra['position_m']['median']:.4f} m, 95th pct "
        f"{ra['position_m']['p95']:.4g} m, max {ra['position_m']['max']:.4g} m; attitude median "
        f"{ra['attitude_deg']['median']:.3f} deg, max {ra['attitude_deg']['max']:.4g} deg.",
        "",
    ]
    if conv:
        md += [
            f"## Steady-state errors across the {len(conv)} converged runs",
            "",
            "| quantity | axis C1 | axis C2 | axis C3 |",
            "|---|---|---|---|",
        ]
        for key, unit, d in (("position_error_m", "m", 4), ("attitude_error_deg", "deg", 3)):
            a = summary[key]
            name = "E_T" if unit == "m" else "E_R"
            for lab, k in (
                ("mean of the run means", "mean_of_means"),
                ("sd of the run means", "sd_of_means"),
                ("rms of the run stds", "rms_of_stds"),
                ("pooled rms", "pooled_rms_per_axis"),
            ):
                md.append(
                    f"| {name} {lab} [{unit}] | " + " | ".join(f"{v:.{d}f}" for v in a[k]) + " |"
                )
        md.append("")
        for key, unit, d in (("position_error_m", "m", 4), ("attitude_error_deg", "deg", 3)):
            r3 = summary[key]["rms_3d"]
            md.append(
                f"- 3D rms {'position' if unit == 'm' else 'attitude'} [{unit}] (converged): mean "
                f"{r3['mean']:.{d}f}, median {r3['median']:.{d}f}, 95th pct {r3['p95']:.{d}f}, "
                f"max {r3['max']:.{d}f}."
            )
        w3 = summary["within_3sigma_mean"]
        md += [
            f"- Samples inside the filter's own 3-sigma (steady state, mean over converged runs): "
            f"position {100 * w3['position']:.1f} %, attitude {100 * w3['attitude']:.1f} % "
            "(99.7 % if consistent and Gaussian).",
            "",
            "## Consistency: average NEES over the runs",
            "",
            "Bounds: two-sided 95 % `chi2.ppf([0.025, 0.975], dof N) / N`, N = number of runs "
            "averaged. s.s. = steady state.",
            "",
            "| runs | ANEES | dof | 95 % bounds | mean (s.s.) | median (s.s.) | inside (s.s.) | "
            "above (s.s.) | inside (whole run) |",
            "|---|---|---|---|---|---|---|---|---|",
            *_nees_rows(cons, f"{cons['n_runs']} converged"),
        ]
        if cons_all.get("n_runs", 0) > cons.get("n_runs", 0):
            md += _nees_rows(cons_all, f"all {cons_all['n_runs']}")
        md += [
            "",
            "`prior_full`: predicted pose at each measurement time against the full 6x6 pose "
            "covariance (error = [E_T, true-minus-estimate rotation]); `posterior_diag`: "
            "posterior error against the per-axis sigmas only (correlations ignored, "
            "approximate). ANEES above the upper bound = the filter is over-confident, below = "
            "pessimistic.",
            "",
        ]
    ist = summary["inertia"]
    if ist:
        t5 = ist["time_to_5pct_s"]
        md += [
            "## Estimated inertia across the converged runs",
            "",
            f"- Prior error (largest of the two ratios): median "
            f"{100 * ist['prior_ratio_error_max_rel']['median']:.1f} %, max "
            f"{100 * ist['prior_ratio_error_max_rel']['max']:.1f} %.",
            f"- At the end: median {100 * ist['ratio_error_max_rel']['median']:.2f} %, 95th pct "
            f"{100 * ist['ratio_error_max_rel']['p95']:.2f} %, max "
            f"{100 * ist['ratio_error_max_rel']['max']:.2f} %; "
            f"{100 * ist['within_5pct_at_end']:.0f} % of runs within 5 %; principal axes error "
            f"median {ist['axes_error_max_deg']['median']:.2f} deg, max "
            f"{ist['axes_error_max_deg']['max']:.2f} deg.",
            f"- Time to be within 5 % for good: {t5['n']} runs, median "
            + (f"{t5['median']:.0f} s, max {t5['max']:.0f} s." if t5["n"] else "n/a.")
            + (
                f" Average NEES of the two ratios at the end {ist['ratios_anees']:.2f} against the "
                f"95 % band {ist['ratios_anees_bounds_95'][0]:.2f} - "
                f"{ist['ratios_anees_bounds_95'][1]:.2f}."
                if ist["ratios_anees"] is not None
                else ""
            ),
            "",
        ]
    md += ["## Figures", "", *[f"![{f}]({f})" for f in figs], ""]
    md += [
        "Files: `montecarlo.csv` (one row per run, with the drawn a-priori errors), "
        "`montecarlo.json` (aggregate), run records and time series in `runs/`.",
        "",
    ]
    (out / "montecarlo.md").write_text("\n".join(md))
    files = {
        "csv": out / "montecarlo.csv",
        "json": out / "montecarlo.json",
        "md": out / "montecarlo.md",
        "figures": figs,
    }
    return MonteCarloResult(records, summary, files)


def montecarlo(
    scenario="roe3",
    seeds: int = 20,
    out_dir="runs/montecarlo",
    workers: int = 2,
    scheduler_address: str | None = None,
    window_s: float = 1000.0,
    overrides: dict | None = None,
    draw_initial: bool = True,
    progress=None,
    draw_inertia: bool = False,
) -> MonteCarloResult:
    """Run (or resume) `seeds` runs of `scenario` with random noise and a-priori errors (and,
    with `draw_inertia`, inertia-prior errors), then write the statistics and consistency
    report in `out_dir`."""
    from ..simulation.scenario import with_overrides

    if draw_inertia and not draw_initial:
        raise InputError("draw_inertia needs draw_initial (the inertia error is part of the draw)")
    jobs = montecarlo_jobs(scenario, seeds, window_s, overrides, draw_initial, draw_inertia)
    records = run_campaign(jobs, out_dir, workers, scheduler_address, progress)
    base = jobs[0].scenario
    eff = with_overrides(base, overrides) if overrides else base
    return write_montecarlo_report(out_dir, records, eff)


__all__ = [
    "MonteCarloResult",
    "consistency",
    "draw_initial_errors",
    "initial_sigmas",
    "montecarlo",
    "montecarlo_jobs",
    "nees_bounds",
    "write_montecarlo_report",
]
