"""Stress tests of the navigation filter (Sharma & D'Amico, Figures 15-19 and beyond).

Three sweeps on a scenario (default roe3, one orbit, statistics over the last 1000 s), each
level run with several measurement-noise seeds as one resumable campaign (analysis.campaign):

- ``noise``: ``measurements.pixel_noise_px`` (1-sigma end-point noise, px), Figures 15-16;
- ``interval``: ``measurements.interval_s`` (s, a multiple of ``step_s``), Figures 17-18, run
  with the paper's Keplerian filter dynamics and with the J2 option as a second series;
- ``init-error``: a bias ``b`` added to the a-priori position in each camera axis,
  ``filter.position_error_m = [b, b, b]`` (m), Figure 19. As in ``spacepose run`` the filter's
  initial position 1-sigma equals the bias (floored at 1 cm).

Outputs in ``out_dir``: ``stress_<kind>.csv`` (one row per run), ``stress_<kind>_levels.csv``
(per-level statistics across seeds), ``stress_<kind>.md`` and PNG figures. A run counts as
converged when its steady-state 3D rms position error is finite and below
``campaign.CONVERGED_RMS_M`` (0.5 m).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io_atomic import staged_files
from .campaign import CONVERGED_RMS_M, Job, run_campaign, track_outcome

KINDS = ("noise", "interval", "init-error")

DEFAULT_LEVELS = {
    "noise": (1.0, 2.0, 5.0, 10.0, 15.0, 20.0),
    "interval": (1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0),
    "init-error": (0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 1.0),
}

_INFO = {
    "noise": dict(
        key="measurements.pixel_noise_px",
        unit="px",
        label="pixel noise 1-sigma [px]",
        title="measurement noise",
        figures="Figures 15-16",
    ),
    "interval": dict(
        key="measurements.interval_s",
        unit="s",
        label="measurement update interval [s]",
        title="measurement update interval",
        figures="Figures 17-18",
    ),
    "init-error": dict(
        key="filter.position_error_m",
        unit="m",
        label="a-priori position bias per camera axis [m]",
        title="a-priori position error",
        figures="Figure 19",
    ),
}

# the image loop's sweeps (analysis.image_stress) report through the same writer
_INFO["images-noise"] = dict(
    series="the sky (black, earth, clutter: the Earth behind the target)",
    seeds="sensor-noise",
    key="sensor.read_noise_e",
    unit="e",
    label="sensor read noise 1-sigma [e-]",
    title="image loop: sensor read noise",
    figures="Figures 15-16, with rendered images,",
)
_INFO["images-interval"] = dict(
    series="the sky (black, earth, clutter: the Earth behind the target)",
    seeds="sensor-noise",
    key="measurements.interval_s",
    unit="s",
    label="frame interval [s]",
    title="image loop: frame interval",
    figures="Figures 17-18, with rendered images,",
)

AXES = ("c1", "c2", "c3")
RUN_COLUMNS = (
    ["kind", "series", "level", "seed", "run_id", "status", "converged"]
    + [f"et_mean_{a}_m" for a in AXES]
    + [f"et_std_{a}_m" for a in AXES]
    + ["et_rms_3d_m"]
    + [f"er_mean_{a}_deg" for a in AXES]
    + [f"er_std_{a}_deg" for a in AXES]
    + ["er_rms_3d_deg", "nees_post_diag_ss", "nees_prior_full_ss", "runtime_s"]
    + ["outcome", "losses", "time_to_converge_s"]
)
LEVEL_COLUMNS = (
    ["kind", "series", "level", "n_runs", "n_converged"]
    + [f"et_mean_{a}_m" for a in AXES]
    + [f"et_std_{a}_m" for a in AXES]
    + [f"et_mean_sd_{a}_m" for a in AXES]
    + ["et_rms_3d_median_m", "et_rms_3d_max_m"]
    + [f"er_mean_{a}_deg" for a in AXES]
    + [f"er_std_{a}_deg" for a in AXES]
    + [f"er_mean_sd_{a}_deg" for a in AXES]
    + ["er_rms_3d_median_deg", "er_rms_3d_max_deg"]
    + ["n_lost", "n_crashed", "n_silent", "time_to_converge_median_s"]
)


def check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise InputError(f"unknown stress kind {kind!r}: choose one of {list(KINDS)}")
    return kind


def parse_levels(text) -> tuple[float, ...] | None:
    """'1,2,5,10' -> (1.0, 2.0, 5.0, 10.0); None -> None (the defaults). InputError on empty,
    non-numeric, non-finite or duplicate entries."""
    if text is None:
        return None
    if isinstance(text, str):
        parts = [p.strip() for p in text.replace(";", ",").split(",")]
        if not text.strip() or any(p == "" for p in parts):
            raise InputError(f"levels must be a comma-separated list of numbers, got {text!r}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise InputError(
                f"levels must be a comma-separated list of numbers, got {text!r}"
            ) from None
    else:
        try:
            values = [float(v) for v in text]
        except (TypeError, ValueError):
            raise InputError(f"levels must be numbers, got {text!r}") from None
        if not values:
            raise InputError("levels must not be empty")
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"levels must be finite, got {text!r}")
    if len(set(values)) != len(values):
        raise InputError(f"levels must not repeat, got {text!r}")
    return tuple(values)


def _check_level(kind: str, level: float, step_s: float) -> None:
    if kind == "noise" and not level > 0:
        raise InputError(f"noise levels must be > 0 px, got {level:g}")
    if kind == "init-error" and not level >= 0:
        raise InputError(f"init-error levels must be >= 0 m, got {level:g}")
    if kind == "interval":
        if not level > 0:
            raise InputError(f"interval levels must be > 0 s, got {level:g}")
        r = level / step_s
        if abs(r - round(r)) > 1e-9 * max(1.0, r):
            raise InputError(
                f"interval level {level:g} s is not a multiple of the scenario step {step_s:g} s"
            )


def _check_seeds(seeds) -> int:
    if isinstance(seeds, bool) or not isinstance(seeds, int | np.integer) or seeds < 1:
        raise InputError(f"seeds must be an integer >= 1, got {seeds!r}")
    return int(seeds)


def stress_jobs(
    kind: str,
    scenario="roe3",
    levels=None,
    seeds: int = 10,
    window_s: float = 1000.0,
    overrides: dict | None = None,
) -> list[Job]:
    """The campaign of one sweep: every (series, level, seed). Seeds are the scenario's
    ``measurements.seed`` + 0..seeds-1 (seed index 0 reproduces ``spacepose run``)."""
    from ..simulation.scenario import Scenario, load_scenario, with_overrides

    check_kind(kind)
    seeds = _check_seeds(seeds)
    levels = parse_levels(levels) or DEFAULT_LEVELS[kind]
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    overrides = dict(overrides or {})
    eff = with_overrides(base, overrides) if overrides else base
    for lv in levels:
        _check_level(kind, lv, eff.step_s)
    series = ("keplerian", "j2") if kind == "interval" else (eff.filter.dynamics,)
    info = _INFO[kind]
    jobs = []
    for ser in series:
        for lv in levels:
            value = [lv, lv, lv] if kind == "init-error" else lv
            ov = {**overrides, info["key"]: value}
            if kind == "interval":
                ov["filter.dynamics"] = ser
            for i in range(seeds):
                seed = eff.measurements.seed + i
                tag = f"{kind}_{ser}_{lv:g}{info['unit']}_seed{seed}"
                jobs.append(
                    Job(
                        run_id=tag,
                        overrides=ov,
                        seed=seed,
                        scenario=base,
                        window_s=window_s,
                        meta={"kind": kind, "series": ser, "level": lv},
                    )
                )
    return jobs


# ---------------------------------------------------------------------------------------------
def _nan(v):
    return float("nan") if v is None else float(v)


def _vec(rec, key, stat):
    d = rec.get(key)
    if not d:
        return [float("nan")] * 3
    return [_nan(x) for x in d[stat]]


def _run_row(rec) -> list:
    m = rec["job"]["meta"]
    nees = rec.get("nees") or {}
    return [
        m["kind"],
        m["series"],
        m["level"],
        rec["seed"],
        rec["run_id"],
        rec["status"],
        int(bool(rec.get("converged"))),
        *_vec(rec, "position_error_m", "mean"),
        *_vec(rec, "position_error_m", "std"),
        _nan((rec.get("position_error_m") or {}).get("rms_3d")),
        *_vec(rec, "attitude_error_deg", "mean"),
        *_vec(rec, "attitude_error_deg", "std"),
        _nan((rec.get("attitude_error_deg") or {}).get("rms_3d")),
        _nan((nees.get("posterior_diag_6d") or {}).get("mean_ss")),
        _nan((nees.get("prior_full_6d") or {}).get("mean_ss")),
        _nan(rec["runtime_s"].get("total")),
        track_outcome(rec),
        int((rec.get("track") or {}).get("losses") or 0),
        _nan((rec.get("track") or {}).get("time_to_converge_s")),
    ]


def level_table(records: list[dict]) -> list[dict]:
    """Per (series, level) statistics across seeds. Over the CONVERGED runs only (a diverged
    run's km-level errors would swamp them; NaN when none converged): mean of the steady-state
    means (`mean`), rms of the steady-state stds (`std`, the typical within-run spread), std
    across seeds of the means (`mean_sd`). Over ALL runs: median and max 3D rms, and the
    converged count."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        m = r["job"]["meta"]
        groups.setdefault((m["series"], float(m["level"])), []).append(r)
    rows = []
    for (ser, lv), recs in sorted(groups.items(), key=lambda kv: (kv[0][0] != "keplerian", kv[0])):
        row = {"kind": recs[0]["job"]["meta"]["kind"], "series": ser, "level": lv}
        row["n_runs"] = len(recs)
        conv = [r for r in recs if r.get("converged")]
        row["n_converged"] = len(conv)
        outcomes = [track_outcome(r) for r in recs]
        row["n_lost"] = outcomes.count("lost")
        row["n_crashed"] = outcomes.count("crashed")
        row["n_silent"] = outcomes.count("silent")
        ttc = [(r.get("track") or {}).get("time_to_converge_s") for r in conv]
        ttc = [x for x in ttc if x is not None]
        row["ttc_median_s"] = float(np.median(ttc)) if ttc else float("nan")
        for key, short in (("position_error_m", "et"), ("attitude_error_deg", "er")):
            means = np.array([_vec(r, key, "mean") for r in conv]).reshape(-1, 3)
            stds = np.array([_vec(r, key, "std") for r in conv]).reshape(-1, 3)
            rms = np.array([_nan((r.get(key) or {}).get("rms_3d")) for r in recs])
            with np.errstate(all="ignore"), _quiet():
                row[f"{short}_mean"] = np.nanmean(means, axis=0).tolist()
                row[f"{short}_std"] = np.sqrt(np.nanmean(stds**2, axis=0)).tolist()
                row[f"{short}_mean_sd"] = (
                    np.nanstd(means, axis=0, ddof=1) if len(conv) > 1 else np.full(3, np.nan)
                ).tolist()
                row[f"{short}_rms_median"] = float(np.nanmedian(rms))
                row[f"{short}_rms_max"] = float(np.nanmax(rms))
        rows.append(row)
    return rows


class _quiet:
    """Silence numpy's 'mean of empty slice' warnings (all-NaN groups of diverged runs)."""

    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        self._w.__exit__(*exc)


def _level_row(row) -> list:
    out = [row["kind"], row["series"], row["level"], row["n_runs"], row["n_converged"]]
    for short in ("et", "er"):
        out += row[f"{short}_mean"] + row[f"{short}_std"] + row[f"{short}_mean_sd"]
        out += [row[f"{short}_rms_median"], row[f"{short}_rms_max"]]
    return out + [row["n_lost"], row["n_crashed"], row["n_silent"], row["ttc_median_s"]]


def _write_rows(path: Path, header, rows) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])
    tmp.replace(path)


# ---------------------------------------------------------------------------------------------
def plot_sweep(out: Path, kind: str, records: list[dict], rows: list[dict]) -> list[str]:
    """Figures like the paper's 15-19: per camera axis, the steady-state mean error against the
    level (marker: mean over seeds; bar: +-1 within-run std; dots: each seed's mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .report import save_figure

    info = _INFO[kind]
    series = list(dict.fromkeys(r["series"] for r in rows))
    colors = {"keplerian": "C0", "j2": "C3"}
    levels = sorted({r["level"] for r in rows})
    span = (max(levels) - min(levels)) or 1.0
    files = []
    for key, short, unit, sym in (
        ("position_error_m", "et", "m", "E_{T,"),
        ("attitude_error_deg", "er", "deg", "E_{R,"),
    ):
        fig, axes = plt.subplots(3, 1, figsize=(7.5, 8), sharex=True)
        for j, ser in enumerate(series):
            dx = (j - (len(series) - 1) / 2) * 0.012 * span
            sr = [r for r in rows if r["series"] == ser]
            x = np.array([r["level"] for r in sr]) + dx
            for i, ax in enumerate(axes):
                mean = np.array([r[f"{short}_mean"][i] for r in sr])
                std = np.array([r[f"{short}_std"][i] for r in sr])
                ax.errorbar(
                    x,
                    mean,
                    yerr=std,
                    fmt="o-",
                    ms=4,
                    capsize=3,
                    lw=1,
                    color=colors.get(ser, f"C{j}"),
                    label=f"{ser}: mean ± std" if i == 0 else None,
                )
                recs = [
                    r for r in records if r["job"]["meta"]["series"] == ser and r.get("converged")
                ]
                xs = [float(r["job"]["meta"]["level"]) + dx for r in recs]
                ys = [_vec(r, key, "mean")[i] for r in recs]
                ax.plot(xs, ys, ".", ms=3, alpha=0.4, color=colors.get(ser, f"C{j}"))
        for i, ax in enumerate(axes):
            ax.axhline(0, color="0.5", lw=0.6)
            ax.set_ylabel(f"${sym}C_{i + 1}}}$ [{unit}]")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8, loc="best")
        n_seeds = max(r["n_runs"] for r in rows)
        axes[0].set_title(
            f"Steady-state {'position' if short == 'et' else 'attitude'} error vs "
            f"{info['title']}\n({n_seeds} seeds per level, converged runs only; dots: per seed)",
            fontsize=10,
        )
        axes[-1].set_xlabel(info["label"])
        f = save_figure(
            fig, out, f"stress_{kind}_{'position' if short == 'et' else 'attitude'}.png"
        )
        files.append(f)
    # 3D rms of every run against the level (log scale): shows divergence at a glance
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for j, ser in enumerate(series):
        recs = [r for r in records if r["job"]["meta"]["series"] == ser]
        sr = [r for r in rows if r["series"] == ser]
        c = colors.get(ser, f"C{j}")
        for ax, key, short in (
            (axes[0], "position_error_m", "et"),
            (axes[1], "attitude_error_deg", "er"),
        ):
            ax.plot(
                [float(r["job"]["meta"]["level"]) for r in recs],
                [_nan((r.get(key) or {}).get("rms_3d")) for r in recs],
                ".",
                color=c,
                alpha=0.5,
            )
            ax.plot(
                [r["level"] for r in sr],
                [r[f"{short}_rms_median"] for r in sr],
                "-",
                color=c,
                label=f"{ser} (median)",
            )
    axes[0].axhline(CONVERGED_RMS_M, color="k", ls=":", lw=0.8, label="converged threshold")
    axes[0].set_ylabel("steady-state 3D rms position error [m]")
    axes[1].set_ylabel("steady-state 3D rms attitude error [deg]")
    for ax in axes:
        ax.set_yscale("log")
        ax.set_xlabel(info["label"])
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    f = save_figure(fig, out, f"stress_{kind}_rms.png")
    files.append(f)
    return files


def _fit_line(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return None
    A = np.vstack([x[ok], np.ones(ok.sum())]).T
    (slope, icpt), *_ = np.linalg.lstsq(A, y[ok], rcond=None)
    pred = A @ [slope, icpt]
    ss = np.sum((y[ok] - y[ok].mean()) ** 2)
    r2 = 1 - np.sum((y[ok] - pred) ** 2) / ss if ss > 0 else float("nan")
    return float(slope), float(icpt), float(r2)


def _observations(kind: str, rows: list[dict]) -> list[str]:
    """Factual one-liners computed from the level table (no claims beyond the numbers)."""
    unit = _INFO[kind]["unit"]
    lines = []
    for ser in dict.fromkeys(r["series"] for r in rows):
        sr = [r for r in rows if r["series"] == ser]
        lv = [r["level"] for r in sr]
        conv = [r for r in sr if r["n_converged"]]
        if not conv:
            lines.append(f"- `{ser}`: no level converged.")
            continue
        lo, hi = conv[0], conv[-1]
        for i, ax in enumerate(("C1", "C2", "C3")):
            lines.append(
                f"- `{ser}` E_T,{ax}: mean {lo['et_mean'][i]:+.4f} ± {lo['et_std'][i]:.4f} m at "
                f"{lo['level']:g} {unit} -> {hi['et_mean'][i]:+.4f} ± {hi['et_std'][i]:.4f} m at "
                f"{hi['level']:g} {unit} (converged runs)."
            )
        c3_rms = [math.hypot(r["et_mean"][2], r["et_std"][2]) for r in sr]
        fit = _fit_line(lv, c3_rms)  # converged runs; NaN levels skipped
        if fit:
            lines.append(
                f"- `{ser}` C3 position rms (sqrt(mean² + std²)) vs level: slope "
                f"{fit[0]:.4g} m/{unit}, intercept {fit[1]:.4g} m, R² {fit[2]:.3f}."
            )
        att = [r["er_rms_median"] for r in sr]
        lines.append(
            f"- `{ser}` attitude 3D rms (median over seeds): "
            + ", ".join(f"{a:.2f}" for a in att)
            + f" deg at levels {', '.join(f'{v:g}' for v in lv)} {unit}."
        )
        conv = ", ".join(f"{r['n_converged']}/{r['n_runs']}" for r in sr)
        lines.append(f"- `{ser}` converged runs per level: {conv}.")
    return lines


def write_stress_report(
    kind: str, records: list[dict], out_dir, scenario_name: str = "roe3"
) -> dict:
    """stress_<kind>.csv, stress_<kind>_levels.csv, stress_<kind>.md and figures, replacing
    the previous report's files together (io_atomic.staged_files)."""
    target = Path(out_dir)
    with staged_files(target) as tmp:
        files = _write_stress_report(kind, records, tmp, scenario_name)
    return {**files, **{k: target / files[k].name for k in ("csv", "levels_csv", "md")}}


def _write_stress_report(kind: str, records: list[dict], out: Path, scenario_name: str) -> dict:
    info = _INFO[kind]
    records = sorted(
        records,
        key=lambda r: (
            r["job"]["meta"]["series"] != "keplerian",
            r["job"]["meta"]["series"],
            r["job"]["meta"]["level"],
            r["seed"],
        ),
    )
    csv_path = out / f"stress_{kind}.csv"
    _write_rows(csv_path, RUN_COLUMNS, [_run_row(r) for r in records])
    rows = level_table(records)
    lv_path = out / f"stress_{kind}_levels.csv"
    _write_rows(lv_path, LEVEL_COLUMNS, [_level_row(r) for r in rows])
    figs = plot_sweep(out, kind, records, rows)
    r0 = records[0]
    window = r0["job"]["window_s"]
    seeds = sorted({r["seed"] for r in records})
    md = [
        f"# Stress test: {info['title']} ({info['figures']} of Sharma & D'Amico)",
        "",
        f"Scenario `{scenario_name}`, {r0['duration_s']:.0f} s per run, statistics over the last "
        f"{window:g} s; `{info['key']}` swept, {len(seeds)} "
        f"{info.get('seeds', 'measurement-noise')} seeds ({seeds[0]}..{seeds[-1]}) per level; "
        f"{len(records)} runs. "
        f"Series = {info.get('series', 'filter dynamics')}. "
        f"Converged: steady-state 3D rms position < {CONVERGED_RMS_M:g} m and finite.",
        "",
        "Per level, over the **converged** runs (`conv.` = converged / all): mean of the runs' "
        "steady-state mean error ± the rms over seeds of the runs' steady-state std (the "
        "paper's mean ± std of one run, averaged over seeds); `sd(mean)` is the seed-to-seed "
        "standard deviation of the steady-state mean. The 3D rms median (max) is over all "
        "runs, diverged ones included (see the `_rms` figure).",
        "",
    ]
    for key, short, unit, digits in (
        ("position", "et", "m", 4),
        ("attitude", "er", "deg", 2),
    ):
        md += [
            f"## Steady-state {key} error [{unit}]",
            "",
            "| series | level | conv. | C1 | C2 | C3 | sd(mean) C1, C2, C3 | 3D rms median (max) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            cells = [
                f"{m:+.{digits}f} ± {s:.{digits}f}" if math.isfinite(m) else "n/a"
                for m, s in zip(r[f"{short}_mean"], r[f"{short}_std"], strict=True)
            ]
            sd = ", ".join(
                f"{v:.{digits}f}" if math.isfinite(v) else "n/a" for v in r[f"{short}_mean_sd"]
            )
            md.append(
                f"| {r['series']} | {r['level']:g} {info['unit']} | "
                f"{r['n_converged']}/{r['n_runs']} | "
                + " | ".join(cells)
                + f" | {sd} | {r[f'{short}_rms_median']:.{digits}f} "
                f"({r[f'{short}_rms_max']:.{digits}f}) |"
            )
        md.append("")
    outcomes = [track_outcome(r) for r in records]
    md += [
        "## Track outcomes",
        "",
        f"Of {len(records)} runs: {outcomes.count('converged')} converged, "
        f"{outcomes.count('lost')} not converged and said so (not tracking in the steady-state "
        f"window), {outcomes.count('crashed')} stopped by a numerical error, "
        f"**{outcomes.count('silent')} silent divergences** (not converged while claiming to "
        f"track). {sum(bool((r.get('track') or {}).get('lost')) for r in records)} runs "
        "declared a track lost at some time (then re-acquired or not).",
        "",
        "| series | level | lost (said so) | crashed | silent | time to converge, median [s] |",
        "|---|---|---|---|---|---|",
        *[
            f"| {r['series']} | {r['level']:g} {info['unit']} | {r['n_lost']} | "
            f"{r['n_crashed']} | {r['n_silent']} | "
            + (f"{r['ttc_median_s']:.0f}" if math.isfinite(r["ttc_median_s"]) else "n/a")
            + " |"
            for r in rows
        ],
        "",
    ]
    md += ["## Observations (computed)", "", *_observations(kind, rows), ""]
    failed = [r for r in records if r["status"] != "ok"]
    if failed:
        md += [
            f"Diverged runs (numerical breakdown): {', '.join(r['run_id'] for r in failed)}.",
            "",
        ]
    md += ["## Figures", "", *[f"![{f}]({f})" for f in figs], ""]
    md += [
        f"Files: `{csv_path.name}` (one row per run), `{lv_path.name}` (per level), run records "
        "in `runs/`.",
        "",
    ]
    md_path = out / f"stress_{kind}.md"
    md_path.write_text("\n".join(md))
    return {"csv": csv_path, "levels_csv": lv_path, "md": md_path, "figures": figs, "rows": rows}


@dataclass
class StressResult:
    kind: str
    records: list[dict]
    files: dict = field(default_factory=dict)

    @property
    def levels(self) -> list[dict]:
        return self.files.get("rows", [])


def stress(
    kind: str,
    scenario="roe3",
    levels=None,
    seeds: int = 10,
    out_dir="runs/stress",
    workers: int = 2,
    scheduler_address: str | None = None,
    window_s: float = 1000.0,
    overrides: dict | None = None,
    progress=None,
) -> StressResult:
    """Run (or resume) one sweep and write its reports in `out_dir` (run files in
    ``out_dir/runs``). `levels`: sequence or '1,2,5' (None: :data:`DEFAULT_LEVELS`);
    `overrides`: applied to the scenario before the swept key (e.g. a shorter duration)."""
    jobs = stress_jobs(kind, scenario, levels, seeds, window_s, overrides)
    records = run_campaign(jobs, out_dir, workers, scheduler_address, progress)
    files = write_stress_report(kind, records, out_dir, jobs[0].scenario.name)
    return StressResult(kind, records, files)


def reproduce_stress(
    out_dir="runs/stress",
    seeds: int = 10,
    workers: int = 2,
    scheduler_address: str | None = None,
    scenario="roe3",
    window_s: float = 1000.0,
    overrides: dict | None = None,
    progress=None,
) -> dict[str, StressResult]:
    """The paper's three sweeps with the default levels as ONE campaign (one cluster, balanced
    load), then the three reports."""
    per_kind = {k: stress_jobs(k, scenario, None, seeds, window_s, overrides) for k in KINDS}
    jobs = [j for js in per_kind.values() for j in js]
    records = run_campaign(jobs, out_dir, workers, scheduler_address, progress)
    by_id = {r["run_id"]: r for r in records}
    results = {}
    for k, js in per_kind.items():
        recs = [by_id[j.run_id] for j in js]
        files = write_stress_report(k, recs, out_dir, js[0].scenario.name)
        results[k] = StressResult(k, recs, files)
    return results


__all__ = [
    "DEFAULT_LEVELS",
    "KINDS",
    "StressResult",
    "level_table",
    "parse_levels",
    "reproduce_stress",
    "stress",
    "stress_jobs",
    "write_stress_report",
]
