"""`reproduce table4`: the paper's three reference trajectories and Table 4 beside ours."""

from __future__ import annotations

from pathlib import Path

from ..io_atomic import staged_dir
from ..validation import check_output_dir, check_run, check_seed
from .errors import PAPER_TABLE4, paper_rms_3d
from .report import TABLE4_HEADER, plot_trajectory, table4_rows, write_csv
from .run import run_scenario

CASES = ("roe1", "roe2", "roe3")


def reproduce_table4(
    out_dir, seed: int | None = None, progress=None, overrides: dict | None = None
) -> dict:
    """Run roe1-3 (each in out_dir/<case>) and write table4.md and table4.csv in out_dir.

    `overrides` (scenario fields, e.g. {"filter.attitude_dynamics": "constant_rate"} for the
    paper's own attitude model) apply to all three cases; each row names its attitude model."""
    from ..simulation.scenario import load_scenario

    seed = check_seed(seed)
    target = check_output_dir(out_dir)
    scenarios = {name: load_scenario(name) for name in CASES}
    if overrides:
        scenarios = {n: sc.with_overrides(overrides) for n, sc in scenarios.items()}
    for sc in scenarios.values():
        check_run(sc, seed)
    with staged_dir(target) as out:  # the table and its three runs change together
        results = {}
        for name, sc in scenarios.items():
            cb = None if progress is None else (lambda stage, f, n=name: progress(n, stage, f))
            results[name] = run_scenario(sc, out / name, seed=seed, progress=cb)
        _write_table(out, results)
    return {n: r.summary for n, r in results.items()}


def _write_table(out: Path, results: dict) -> None:
    lines = [
        "# Table 4 reproduced: steady-state errors (last 1000 s), mean ± std",
        "",
        "Each of our rows names the filter's attitude model: the paper's constant rate, or "
        "Euler's equations with the inertia estimated (the default; it falls back to the "
        "constant inertial rate while the target spins about a principal axis).",
        "",
        *TABLE4_HEADER,
    ]
    rows = []
    for name, res in results.items():
        lines += table4_rows(name, res.summary)
        s = res.summary
        p = PAPER_TABLE4[name]
        rows.append(
            [
                name,
                *s["position_error_m"]["mean"],
                *s["position_error_m"]["std"],
                s["position_error_m"]["rms_3d"],
                paper_rms_3d(p["position_mean"], p["position_std"]),
                *s["attitude_error_deg"]["mean"],
                *s["attitude_error_deg"]["std"],
                s["attitude_error_deg"]["rms_3d"],
                paper_rms_3d(p["attitude_mean"], p["attitude_std"]),
            ]
        )
    traj = plot_trajectory(out, {n: r.truth for n, r in results.items()})
    lines += ["", f"![trajectories]({traj})", ""]
    (out / "table4.md").write_text("\n".join(lines) + "\n")
    header = (
        ["case"]
        + [f"et_{s}_c{i}_m" for s in ("mean", "std") for i in (1, 2, 3)]
        + ["et_rms_3d_m", "paper_et_rms_3d_m"]
        + [f"er_{s}_c{i}_deg" for s in ("mean", "std") for i in (1, 2, 3)]
        + ["er_rms_3d_deg", "paper_er_rms_3d_deg"]
    )
    import csv

    with (out / "table4.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


__all__ = ["reproduce_table4", "write_csv"]
