"""`spacepose run --images`: the navigation filter on rendered images (analysis.image_run).

`spacepose run --images` (cli.py) calls `run_images_on` with the scenario it loaded.
"""

from __future__ import annotations

from pathlib import Path

import typer

from .errors import FilterDiverged, NoPoseFound, SpaceposeError


def run_images_on(
    sc,
    out: Path | None = None,
    earth: bool | str = True,
    seed: int | None = None,
    every: int = 0,
    contact_sheet: bool = True,
    eclipses: bool = True,
    params=None,
):
    """Run `analysis.image_run.run_images` on the Scenario `sc` (with the ImageLoopParams
    `params`, None: the defaults) with a progress bar and print the headline figures; a
    SpaceposeError becomes one `error:` line and exit code 2."""
    from .analysis.image_run import run_images
    from .cli import _fail, _progress, _stage_callback, report_status
    from .navigation.image_loop_params import ImageLoopParams

    try:
        out = out or Path("runs") / f"{sc.name}-images"
        with _progress() as bar:
            res = run_images(
                sc,
                out,
                earth=earth,
                seed=seed,
                every=every,
                contact_sheet=contact_sheet,
                progress=_stage_callback(bar),
                eclipses=eclipses,
                params=params or ImageLoopParams(),
            )
    except FilterDiverged as exc:
        _fail(exc, 1)
    except NoPoseFound as exc:  # computed, but no image initialised: not an input error
        typer.echo(f"no pose found: {' '.join(str(exc).split())}", err=True)
        raise typer.Exit(1) from exc
    except SpaceposeError as exc:
        _fail(exc)
    s = res.summary
    typer.echo(
        f"{sc.name} (images): steady-state 3D rms position {s['position_error_m']['rms_3d']:.4f} "
        f"m, attitude {s['attitude_error_deg']['rms_3d']:.3f} deg"
    )
    tw = s.get("tracked_window")
    if tw:
        typer.echo(
            f"last {s['steady_state_window_s']:.0f} s with images ({tw['window_s'][0]:.0f}-"
            f"{tw['window_s'][1]:.0f} s): {tw['position_error_m']['rms_3d']:.4f} m, "
            f"{tw['attitude_error_deg']['rms_3d']:.3f} deg"
        )
    if "simulated" in s:
        sim = s["simulated"]
        typer.echo(
            f"simulated lines: {sim['position_error_m']['rms_3d']:.4f} m, "
            f"{sim['attitude_error_deg']['rms_3d']:.3f} deg"
        )
    tm = s["images"]["timings"]
    typer.echo(
        "median ms per frame: "
        + ", ".join(f"{k.replace('_ms', '')} {v['median']:.1f}" for k, v in tm.items())
    )
    typer.echo(f"report: {out / 'report.md'}")
    report_status(s, f"{sc.name} (images)")


__all__ = ["run_images_on"]
