"""Files a GNC engineer can open anywhere: CSV time series, JSON summary, PNG plots, Markdown
report with the paper's numbers beside ours."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .errors import PAPER_TABLE4, paper_rms_3d  # noqa: E402

AXES = ("c1", "c2", "c3")


def write_csv(
    path: Path, header: list[str], columns: list[np.ndarray], text: dict | None = None
) -> None:
    """Write equal-length columns (each (N,) or (N,k)) under `header` (k names per column),
    then the text columns `text` ({name: (N,) strings}) after them."""
    cols = [np.asarray(c, float).reshape(len(columns[0]), -1) for c in columns]
    data = np.hstack(cols)
    if data.shape[1] != len(header):
        raise ValueError(f"{path.name}: {len(header)} names for {data.shape[1]} columns")
    cells = np.char.mod("%.10g", data)
    if text:
        cells = np.hstack([cells, np.column_stack([np.asarray(v, str) for v in text.values()])])
        header = [*header, *text]
    with io.StringIO(newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(cells.tolist())
        write_text_atomic(path, f.getvalue())


def write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a reader never sees a half-written file."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_json(path: Path, obj) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2))


def write_time_series(out: Path, truth, run) -> None:
    """truth.csv, estimate.csv, errors.csv (column names in docs/outputs.md)."""
    write_csv(
        out / "truth.csv",
        [
            "t_s",
            "rho_r_m",
            "rho_t_m",
            "rho_n_m",
            "rho_dot_r_m_s",
            "rho_dot_t_m_s",
            "rho_dot_n_m_s",
            "q_c_t_0",
            "q_c_t_1",
            "q_c_t_2",
            "q_c_t_3",
            "t_c_x_m",
            "t_c_y_m",
            "t_c_z_m",
            "omega_t_x_rad_s",
            "omega_t_y_rad_s",
            "omega_t_z_rad_s",
        ],
        [truth.t_s, truth.rho_rtn, truth.rho_dot_rtn, truth.q_c_t, truth.t_c, truth.omega_t],
    )
    write_csv(
        out / "estimate.csv",
        [
            "t_s",
            "q_c_t_0",
            "q_c_t_1",
            "q_c_t_2",
            "q_c_t_3",
            "t_c_x_m",
            "t_c_y_m",
            "t_c_z_m",
            "sigma_t_c1_m",
            "sigma_t_c2_m",
            "sigma_t_c3_m",
            "sigma_r_c1_deg",
            "sigma_r_c2_deg",
            "sigma_r_c3_deg",
            "omega_t_x_rad_s",
            "omega_t_y_rad_s",
            "omega_t_z_rad_s",
            "da",
            "dlambda",
            "dex",
            "dey",
            "dix",
            "diy",
            "lines_used",
            "lines_rejected",
            *ACCEL_COLUMNS,
            *INERTIA_COLUMNS,
        ],
        [
            run.t_s,
            run.q_c_t,
            run.t_c,
            run.sigma_pos_c,
            np.rad2deg(run.sigma_att_c),
            run.omega_t,
            run.roe,
            run.used,
            run.rejected,
            np.full((len(run.t_s), 6), np.nan) if run.accel_rtn is None else run.accel_rtn,
            *_inertia_columns(run),
        ],
        text={"mode": _modes(run)},
    )
    write_csv(
        out / "errors.csv",
        ["t_s", "et_c1_m", "et_c2_m", "et_c3_m", "er_c1_deg", "er_c2_deg", "er_c3_deg"],
        [run.t_s, run.e_t, np.rad2deg(run.e_r)],
    )


# estimated inertia (NaN when not estimated) and the adaptive noise scales (1 when fixed)
INERTIA_COLUMNS = [
    "inertia_ratio_1",
    "inertia_ratio_2",
    "sigma_inertia_ratio_1",
    "sigma_inertia_ratio_2",
    "sigma_inertia_axes_x_deg",
    "sigma_inertia_axes_y_deg",
    "sigma_inertia_axes_z_deg",
    "noise_scale_translational",
    "noise_scale_rotational",
    "tracking",
]


# the empirical differential acceleration (RTN) and its 1-sigma (NaN when not estimated)
ACCEL_COLUMNS = [
    "accel_r_m_s2",
    "accel_t_m_s2",
    "accel_n_m_s2",
    "sigma_accel_r_m_s2",
    "sigma_accel_t_m_s2",
    "sigma_accel_n_m_s2",
]


def _inertia_columns(run) -> list[np.ndarray]:
    n = len(run.t_s)

    def get(a, k):
        return np.full((n, k), np.nan) if a is None else a

    return [
        get(run.inertia_ratios, 2),
        get(run.inertia_ratio_sigma, 2),
        np.rad2deg(get(run.inertia_axes_sigma, 3)),
        np.ones((n, 2)) if run.noise_scale is None else run.noise_scale,
        np.ones(n) if getattr(run, "tracking", None) is None else run.tracking.astype(float),
    ]


def _modes(run) -> np.ndarray:
    """(N,) what the filter was doing at each sample (initiate / track / lost)."""
    mode = getattr(run, "mode", None)
    if mode is not None:
        return np.asarray(mode, str)
    tracking = getattr(run, "tracking", None)
    if tracking is None:
        return np.full(len(run.t_s), "track")
    return np.where(tracking, "track", "lost")


def plot_inertia(out: Path, name: str, run, inertia: dict, outages=()) -> str | None:
    """The estimated moment ratios converging, with +-3 sigma and the truth's ratios about the
    filter's principal axes (dashed), and the adaptive noise scales."""
    if run.inertia_ratios is None or not np.isfinite(run.inertia_ratios).any():
        return None
    t = run.t_s
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax = axes[0]
    _shade_gaps(ax, outages)
    for i, c in enumerate(("C0", "C1")):
        r, s = run.inertia_ratios[:, i], run.inertia_ratio_sigma[:, i]
        ax.plot(t, r, c, lw=1, label=f"$J_{i + 1}/J_3$ estimate")
        ax.fill_between(t, r - 3 * s, r + 3 * s, color=c, alpha=0.15, lw=0)
        ax.axhline(inertia["ratios_truth_about_estimated_axes"][i], color=c, ls="--", lw=0.8)
    ax.set_ylabel("moment ratio")
    ax.set_title(f"{name}: estimated inertia ratios (band: 3 sigma; dashed: truth)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(t, run.noise_scale[:, 0], label="translational")
    ax.plot(t, run.noise_scale[:, 1], label="rotational")
    if np.nanmax(run.noise_scale) / max(np.nanmin(run.noise_scale), 1e-300) > 10:
        ax.set_yscale("log")
    ax.set_ylabel("process-noise scale")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return save_figure(fig, out, "inertia.png")


def _bank_lines(bank: dict | None) -> list[str]:
    """The inertia bank's line of the report (navigation.inertia_bank), if one ran."""
    if not bank:
        return []
    n = len(bank["posterior"]) + len(bank["dropped"])
    p = bank["posterior"][bank["chosen"]]
    return [
        f"- Inertia bank: {n} shapes of the prior (permuted and dual second moments) ran from "
        f"{bank['started_s']:.0f} s to {bank['ended_s']:.0f} s ({bank['how']}); kept "
        f"**{bank['chosen']}**"
        + (" (the prior itself)" if bank["chosen_is_prior"] else "")
        + f" at posterior {p:.4f} after {bank['updates']} updates."
    ]


def inertia_section(s: dict) -> list[str]:
    """Report lines on the estimated inertia and the adaptive noise (empty if neither)."""
    lines = []
    inertia = s.get("inertia")
    if inertia:
        r, sr = inertia["ratios_estimate"], inertia["ratios_sigma"]
        rt, rp = inertia["ratios_truth_about_estimated_axes"], inertia["ratios_prior"]
        ttc = inertia["time_to_5pct_s"]
        lines += [
            "## Estimated inertia (up to scale)",
            "",
            f"Prior: {inertia['prior_source']}; the filter never reads the truth's inertia (the "
            "truth column is for checking).",
            "",
            "| | J1/J3 | J2/J3 | axes 1-sigma [deg] |",
            "|---|---|---|---|",
            f"| prior | {rp[0]:.4f} ± {inertia['ratio_sigma_prior'][0]:.4f} | {rp[1]:.4f} ± "
            f"{inertia['ratio_sigma_prior'][1]:.4f} | "
            + ", ".join(f"{x:.1f}" for x in inertia["axes_sigma_prior_deg"])
            + " |",
            f"| estimate (end) | {r[0]:.4f} ± {sr[0]:.4f} | {r[1]:.4f} ± {sr[1]:.4f} | "
            + ", ".join(f"{x:.2f}" for x in inertia["axes_sigma_deg"])
            + " |",
            f"| truth (about the estimated axes) | {rt[0]:.4f} | {rt[1]:.4f} | axes error "
            + ", ".join(f"{x:.2f}" for x in inertia["axes_error_deg"])
            + " deg |",
            "",
            (
                f"- The Euler model (and the inertia updates) ran for "
                f"{100 * inertia['euler_active_fraction']:.0f} % of the run; the rest of the "
                "time the tumble did not excite the inertia (constant inertial rate, inertia "
                "held as consider states)."
                if inertia.get("euler_active_fraction") is not None
                else ""
            ),
            *_bank_lines(s.get("inertia_bank")),
            "- Both ratios within 5 % of the truth for good "
            + (f"after {ttc:.0f} s." if ttc is not None else "at no time of the run.")
            + " A spin about a principal axis leaves them unobservable: they then stay at the "
            "prior (Euler model used only while the tumble excites them, docs/navigation.md).",
            "",
        ]
    ns = s.get("noise_scale")
    if ns:
        lines += [
            "- Adaptive process noise (scale of the nominal densities, steady-state median): "
            + ", ".join(f"{k} {v['steady_state_median']:.3g}" for k, v in ns.items())
            + ".",
            "",
        ]
    return lines


def save_figure(fig, out: Path, name: str) -> str:
    """Lay out, write `out/name` (PNG, 110 dpi) and close `fig`; returns `name`."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(Path(out) / name, dpi=110)
    plt.close(fig)
    return name


def _shade_gaps(ax, outages):
    for a, b in outages:
        ax.axvspan(a, b, color="0.85", zorder=0, lw=0)


def plot_errors(out: Path, name: str, run, outages=(), zoom_s: float | None = 1000.0) -> list[str]:
    """Figures like the paper's 9-14: errors per camera axis with +-3 sigma bounds."""
    files = []
    t = run.t_s
    for kind, err, sig, unit, scale in (
        ("position", run.e_t, run.sigma_pos_c, "m", 1.0),
        ("attitude", run.e_r, run.sigma_att_c, "deg", np.rad2deg(1.0)),
    ):
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for i, ax in enumerate(axes):
            _shade_gaps(ax, outages)
            ax.plot(t, err[:, i] * scale, lw=0.8, label="error")
            ax.plot(t, 3 * sig[:, i] * scale, "r--", lw=0.8, label=r"$\pm 3\sigma$")
            ax.plot(t, -3 * sig[:, i] * scale, "r--", lw=0.8)
            m = t >= t[-1] - (zoom_s or 0)
            lim = max(np.abs(err[m, i]).max(), 3 * sig[m, i].max()) * scale * 1.5
            if np.isfinite(lim) and lim > 0:
                ax.set_ylim(-lim, lim)
            sym = "E_{T," if kind == "position" else "E_{R,"
            ax.set_ylabel(f"${sym}C_{i + 1}}}$ [{unit}]")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[0].set_title(
            f"{name}: relative {kind} error in the camera frame "
            "(y-range fitted to the steady state)"
        )
        axes[-1].set_xlabel("time [s]")
        f = save_figure(fig, out, f"{kind}_error.png")
        files.append(f)
    return files


def plot_trajectory(out: Path, truths: dict) -> str:
    """Relative trajectories in RTN (like the paper's Figure 8)."""
    fig = plt.figure(figsize=(11, 3.8))
    views = (("T", "R", 1, 0), ("T", "N", 1, 2), ("R", "N", 0, 2))
    for j, (xl, yl, xi, yi) in enumerate(views):
        ax = fig.add_subplot(1, 3, j + 1)
        for name, tr in truths.items():
            ax.plot(tr.rho_rtn[:, xi], tr.rho_rtn[:, yi], lw=1, label=name)
            ax.plot(tr.rho_rtn[0, xi], tr.rho_rtn[0, yi], "ko", ms=3)
        ax.plot(0, 0, "k^", ms=6)
        ax.set_xlabel(f"{xl} [m]")
        ax.set_ylabel(f"{yl} [m]")
        ax.axis("equal")
        ax.grid(alpha=0.3)
    fig.axes[0].legend(fontsize=8)
    fig.suptitle(
        "Relative trajectory of the target in the servicer RTN frame (servicer = triangle)"
    )
    return save_figure(fig, out, "trajectory.png")


def fmt_pm(mean, std, digits=3) -> list[str]:
    return [f"{m:+.{digits}f} ± {s:.{digits}f}" for m, s in zip(mean, std, strict=True)]


def table4_rows(name: str, summary: dict) -> list[str]:
    """Markdown rows ours vs paper for one case."""
    rows = []
    p = PAPER_TABLE4.get(name)
    pos, att = summary["position_error_m"], summary["attitude_error_deg"]
    model = summary.get("attitude_model")
    rows.append(
        f"| {name} | ours{f' ({model})' if model else ''} | "
        + " | ".join(fmt_pm(pos["mean"], pos["std"], 4))
        + f" | {pos['rms_3d']:.4f} | "
        + " | ".join(fmt_pm(att["mean"], att["std"], 2))
        + f" | {att['rms_3d']:.2f} |"
    )
    if p:
        rows.append(
            f"| {name} | paper | "
            + " | ".join(fmt_pm(p["position_mean"], p["position_std"], 4))
            + f" | {paper_rms_3d(p['position_mean'], p['position_std']):.4f} | "
            + " | ".join(fmt_pm(p["attitude_mean"], p["attitude_std"], 2))
            + f" | {paper_rms_3d(p['attitude_mean'], p['attitude_std']):.2f} |"
        )
    return rows


TABLE4_HEADER = [
    "| case | source | E_T,C1 [m] | E_T,C2 [m] | E_T,C3 [m] | 3D rms [m] | E_R,C1 [deg] | "
    "E_R,C2 [deg] | E_R,C3 [deg] | 3D rms [deg] |",
    "|---|---|---|---|---|---|---|---|---|---|",
]


def track_lines(track: dict | None) -> list[str]:
    """The track's life in one or two report bullets (summary.json `track`)."""
    if not track:
        return []
    first = track.get("first_track_s")
    ttc = track.get("time_to_converge_s")
    out = [
        "- Track: "
        + (f"first track {first:.0f} s after the start" if first is not None else "never tracked")
        + (
            f", converged (< 0.1 m, < 2 deg for good) after {ttc:.0f} s"
            if ttc is not None
            else ", not converged at the end"
        )
        + f"; {track.get('losses', 0)} loss(es), {track.get('reacquisitions', 0)} "
        f"re-acquisition(s), {track.get('initiation_failures', 0)} failed initiation fit(s); "
        f"tracking {100 * (track.get('tracking_fraction') or 0):.1f} % of the samples "
        "(estimate.csv `mode`)."
    ]
    if track.get("lost"):
        out.append(f"- First loss at t = {track['lost_at_s']:g} s: {track['reason']}.")
    return out


def write_run_report(
    out: Path, scenario, summary: dict, figures: list[str], extra_sections: list[str] = ()
) -> Path:
    """report.md for one run."""
    s = summary
    lines = [
        f"# spacepose run: {scenario.name}",
        "",
        f"Steady state = last {s['steady_state_window_s']:.0f} s of {s['duration_s']:.0f} s; "
        f"measurements every {s['interval_s']:g} s, {s['lines']} lines, "
        f"{s['pixel_noise_px']:g} px noise; filter dynamics `{s['dynamics']}`, attitude model "
        f"{s.get('attitude_model', 'constant rate')}; truth force model: {s['truth_model']}.",
        "",
        "## Steady-state errors beside the paper's Table 4 (mean ± std per camera axis)",
        "",
        *TABLE4_HEADER,
        *table4_rows(scenario.name, s),
        "",
        f"- Errors inside the filter's 3-sigma: position {100 * s['within_3sigma']['position']:.1f}"
        f" %, attitude {100 * s['within_3sigma']['attitude']:.1f} % of samples (steady state).",
        f"- Lines used: {s['measurements']['used']}, rejected: {s['measurements']['rejected']} "
        f"({s['measurements']['rejected_by_reason']}); skipped updates: "
        f"{s['measurements']['skipped_updates'] or 'none'}. Mean NIS per scalar "
        f"{s['mean_nis']:.2f} (1 for a consistent filter).",
        *track_lines(s.get("track")),
        f"- Run time {s['runtime_s']['total']:.1f} s: "
        + ", ".join(f"{k} {v:.2f} s" for k, v in s["runtime_s"].items() if k != "total")
        + ".",
        "",
        *inertia_section(s),
        "## Figures",
        "",
    ]
    lines += [f"![{f}]({f})" for f in figures]
    lines += ["", *extra_sections]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
