"""Campaign commands of the `spacepose` CLI: `stress`, `montecarlo`, `reproduce stress`.

Each command is a few lines over analysis.stress / analysis.montecarlo; the lead registers
them with ``register(app, reproduce_app)`` in cli.py. Bad input -> one-line error, exit 2.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from .analysis.campaign import CampaignError
from .errors import SpaceposeError

console = Console(stderr=True)

_SCHEDULER_HELP = "address of an existing Dask scheduler, e.g. tcp://host:8786 (default: local)"
_WORKERS_HELP = "local worker processes (1 thread each); 0 = serial in this process"


def _fail(exc: Exception, code: int = 2):
    console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


class _Bar:
    """rich progress bar fed by the campaign's progress(done, total, record) callable; shown
    from the first call (input errors before the campaign starts print no empty bar)."""

    def __init__(self, label: str):
        self.label = label
        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
        )
        self.task = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.task is not None:
            self.bar.stop()
        return False

    def __call__(self, done: int, total: int, record):
        if self.task is None:
            self.bar.start()
            desc = f"{self.label} ({done} on disk)" if done else self.label
            self.task = self.bar.add_task(desc, total=total)
        self.bar.update(self.task, completed=done)


def _positive(name: str, value: int) -> None:
    if value < 1:
        raise SpaceposeError(f"--{name} must be >= 1, got {value}")


def stress(
    kind: str = typer.Argument(..., help="noise | interval | init-error"),
    scenario: str = typer.Option("roe3", help="bundled scenario name or TOML path"),
    levels: str = typer.Option(
        None, help="comma-separated levels, e.g. '1,2,5,10' (default: paper's)"
    ),
    seeds: int = typer.Option(10, help="measurement-noise seeds per level"),
    workers: int = typer.Option(2, help=_WORKERS_HELP),
    scheduler: str = typer.Option(None, help=_SCHEDULER_HELP),
    out: Path = typer.Option(Path("runs/stress"), help="output folder (run files in out/runs)"),
    window: float = typer.Option(1000.0, help="steady-state window [s]"),
    images: bool = typer.Option(
        False,
        "--images",
        help="the image loop (rendered frames): kinds noise (sensor read "
        "noise, e-) and interval (frame interval, s)",
    ),  # fmt: skip
    earth: bool = typer.Option(False, "--earth", help="with --images: the physical Earth"),
    clutter: bool = typer.Option(False, "--clutter", help="with --images: Earth behind target"),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field, repeatable"),
    loop_set: list[str] = typer.Option(
        [], "--loop-set", help="with --images: an image-loop option, repeatable"
    ),
):
    """Stress-test the filter against pixel noise, update interval or a-priori position error
    (paper Figures 15-19); with --images the image loop against sensor noise or the frame
    interval. Resumable: re-running skips finished runs."""
    from .analysis.stress import check_kind, parse_levels
    from .analysis.stress import stress as run_stress
    from .cli import parse_sets

    if (loop_set or earth or clutter) and not images:
        _fail(SpaceposeError("--loop-set, --earth and --clutter need --images"))
    try:
        _positive("seeds", seeds)
        lv = parse_levels(levels)
        overrides = parse_sets(set_) or None
        with _Bar(f"stress {kind}") as bar:
            if images:
                res = _image_stress(kind, scenario, lv, seeds, out, workers, scheduler, window,
                                    overrides, earth, clutter, loop_set, bar)[kind]  # fmt: skip
            else:
                check_kind(kind)
                res = run_stress(
                    kind, scenario, lv, seeds, out, workers, scheduler, window, overrides, bar
                )
    except CampaignError as exc:  # some runs raised: not an input problem
        _fail(exc, 1)
    except SpaceposeError as exc:
        _fail(exc)
    for r in res.levels:
        typer.echo(
            f"{r['series']:9s} {r['level']:8g}: E_T C3 {r['et_mean'][2]:+.4f} ± "
            f"{r['et_std'][2]:.4f} m, 3D rms {r['et_rms_median']:.4f} m, "
            f"converged {r['n_converged']}/{r['n_runs']}, lost (said so) {r['n_lost']}, "
            f"silent {r['n_silent']}"
        )
    typer.echo(f"report: {res.files['md']}")


def montecarlo(
    scenario: str = typer.Option("roe3", help="bundled scenario name or TOML path"),
    seeds: int = typer.Option(20, help="runs (noise seed and a-priori error draw each)"),
    workers: int = typer.Option(2, help=_WORKERS_HELP),
    scheduler: str = typer.Option(None, help=_SCHEDULER_HELP),
    out: Path = typer.Option(Path("runs/montecarlo"), help="output folder"),
    window: float = typer.Option(1000.0, help="steady-state window [s]"),
    draw_inertia: bool = typer.Option(
        False,
        "--draw-inertia",
        help="also draw each run's inertia prior from its covariance about the truth "
        "(filter.inertia_ratio_sigma, inertia_axes_sigma_deg; needs the estimated-inertia model)",
    ),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field, repeatable"),
    images: bool = typer.Option(
        False, "--images", help="image-in-the-loop runs (rendered frames, seeds of the noise)"
    ),
    earth: bool = typer.Option(False, "--earth", help="with --images: the physical Earth"),
    clutter: bool = typer.Option(False, "--clutter", help="with --images: Earth behind target"),
    loop_set: list[str] = typer.Option(
        [],
        "--loop-set",
        help="with --images: an image-loop option, repeatable: "
        "--loop-set clutter_factor=0 (ImageLoopParams, dotted for its groups)",
    ),
):
    """Monte Carlo over noise seeds and a-priori errors: error statistics and NEES consistency.
    With --images: the image loop per seed (first track, flips resolved, losses, steady state)."""
    from .analysis.montecarlo import montecarlo as run_mc
    from .cli import parse_sets

    if loop_set and not images:
        _fail(SpaceposeError("--loop-set needs --images"))
    if images:
        return _image_campaign(
            scenario, seeds, workers, scheduler, out, window, set_, earth, clutter, loop_set
        )
    try:
        _positive("seeds", seeds)
        overrides = parse_sets(set_)
        with _Bar("montecarlo") as bar:
            res = run_mc(
                scenario,
                seeds,
                out,
                workers,
                scheduler,
                window,
                overrides=overrides or None,
                progress=bar,
                draw_inertia=draw_inertia,
            )
    except CampaignError as exc:  # some runs raised: not an input problem
        _fail(exc, 1)
    except SpaceposeError as exc:
        _fail(exc)
    s = res.summary
    if s.get("position_error_m"):
        typer.echo(
            f"{s['n_converged']}/{s['n_runs']} converged; converged runs: 3D rms position median "
            f"{s['position_error_m']['rms_3d']['median']:.4f} m, attitude "
            f"{s['attitude_error_deg']['rms_3d']['median']:.3f} deg"
        )
    c = s["nees"].get("prior_full_6d")
    if c:
        typer.echo(
            f"ANEES (prior, 6 dof, converged runs) steady state {c['anees_mean_ss']:.2f}, "
            f"95 % bounds {c['bounds_95'][0]:.2f}-{c['bounds_95'][1]:.2f}"
        )
    typer.echo(f"report: {res.files['md']}")


def _image_campaign(
    scenario, seeds, workers, scheduler, out, window, set_, earth, clutter, loop_set=()
):
    """`montecarlo --images`: analysis.image_campaign with a progress bar."""
    from .analysis.image_campaign import image_campaign
    from .cli import parse_sets

    sky = "background" if clutter else bool(earth)
    if out == Path("runs/montecarlo"):
        out = Path(
            f"runs/montecarlo-images-{'clutter' if clutter else 'earth' if earth else 'black'}"
        )
    try:
        _positive("seeds", seeds)
        overrides = parse_sets(set_)
        loop = parse_sets(loop_set)
        with _Bar("image-loop campaign") as bar:
            res = image_campaign(
                scenario, seeds, out, sky, workers, scheduler, window, overrides or None, bar,
                loop=loop or None,
            )  # fmt: skip
    except CampaignError as exc:
        _fail(exc, 1)
    except SpaceposeError as exc:
        _fail(exc)
    s = res.summary
    fl = s["flips_resolved"]
    typer.echo(
        f"{s['n_tracked']}/{s['n_runs']} tracked, {s['n_converged']} converged; flips resolved "
        f"{fl['count']}; runs with track losses {s['runs_with_losses']}"
    )
    typer.echo(f"report: {res.files['md']}")


def _image_stress(kinds, scenario, levels, seeds, out, workers, scheduler, window, overrides,
                  earth, clutter, loop_set, bar):  # fmt: skip
    from .analysis.image_stress import image_stress
    from .cli import parse_sets

    sky = "background" if clutter else bool(earth)
    return image_stress(kinds, scenario, levels, seeds, out, sky, workers, scheduler, window,
                        overrides, parse_sets(loop_set) or None, bar)  # fmt: skip


def reproduce_stress(
    out: Path = typer.Option(Path("runs/stress"), help="output folder"),
    seeds: int = typer.Option(10, help="measurement-noise seeds per level"),
    workers: int = typer.Option(2, help=_WORKERS_HELP),
    scheduler: str = typer.Option(None, help=_SCHEDULER_HELP),
    images: bool = typer.Option(
        False, "--images", help="the image loop's two sweeps (sensor noise, frame interval)"
    ),
    earth: bool = typer.Option(False, "--earth", help="with --images: the physical Earth"),
    clutter: bool = typer.Option(False, "--clutter", help="with --images: Earth behind target"),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field, repeatable"),
    window: float = typer.Option(1000.0, help="steady-state window [s]"),
):
    """The paper's three stress sweeps (Figures 15-19) with the default levels, one campaign;
    with --images the image loop's noise and interval sweeps, one campaign."""
    from .analysis.stress import reproduce_stress as run_all
    from .cli import parse_sets

    if (earth or clutter) and not images:
        _fail(SpaceposeError("--earth and --clutter need --images"))
    try:
        _positive("seeds", seeds)
        overrides = parse_sets(set_) or None
        with _Bar("stress sweeps") as bar:
            if images:
                kinds = ("noise", "interval")
                results = _image_stress(kinds, "roe3", None, seeds, out, workers, scheduler,
                                        window, overrides, earth, clutter, (), bar)  # fmt: skip
            else:
                results = run_all(out, seeds, workers, scheduler, "roe3", window, overrides, bar)
    except CampaignError as exc:  # some runs raised: not an input problem
        _fail(exc, 1)
    except SpaceposeError as exc:
        _fail(exc)
    for kind, res in results.items():
        typer.echo(f"{kind}: {res.files['md']}")


def register(app: typer.Typer, reproduce_app: typer.Typer) -> None:
    """Add `stress`, `montecarlo` and `reproduce stress` to the CLI's typer apps."""
    app.command("stress")(stress)
    app.command("montecarlo")(montecarlo)
    reproduce_app.command("stress")(reproduce_stress)


__all__ = ["montecarlo", "register", "reproduce_stress", "stress"]
