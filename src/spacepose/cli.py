"""The `spacepose` command: a few lines over each documented library function."""

from __future__ import annotations

import os

# The filter's matrices are 12x12: a multi-threaded BLAS only adds contention (set before numpy
# is imported; an explicit user setting wins).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# OpenCV's own warnings (e.g. "TIFFRGBAImageOK: Sorry, can not handle images with 32-bit
# samples") duplicate the one-line error the command prints for that file (read before cv2 loads)
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

import json
import signal
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from typer.core import TyperGroup

from .errors import AmbiguousPose, FilterDiverged, NoPoseFound, SpaceposeError
from .io_atomic import COMMITTED
from .validation import (
    check_number,
    check_output_dir,
    check_output_file,
    check_run,
    check_seed,
)


class _Group(TyperGroup):
    """The top-level command group: whatever a command lets through ends as one line and a
    documented exit code (docs/errors.md), never a traceback: Ctrl-C/SIGTERM -> 130, an
    operating-system error (disk full, permission) or MemoryError -> 2."""

    def invoke(self, ctx):
        old = _interrupt_handlers()
        COMMITTED.clear()
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:  # InterruptedAfterCommit too: the swap had finished
            done = ", ".join(str(p) for p in COMMITTED)
            typer.echo(
                f"interrupted: {done} complete and kept; nothing else changed"
                if done
                else "interrupted: the unfinished output was discarded, earlier results are "
                "untouched",
                err=True,
            )
            raise typer.Exit(130) from None
        except OSError as exc:
            where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
            typer.echo(f"error: {where}{exc.strerror or exc}", err=True)
            raise typer.Exit(2) from None
        except MemoryError:
            typer.echo("error: out of memory (reduce the run's size)", err=True)
            raise typer.Exit(2) from None
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _interrupt_handlers() -> dict:
    """SIGINT and SIGTERM unwind as KeyboardInterrupt (partial folders removed, exit 130),
    also when the shell started us with SIGINT ignored (a background job); returns the old
    handlers (none off the main thread)."""
    old = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, _raise_interrupt)
    except ValueError:  # not the main thread
        pass
    return old


app = typer.Typer(
    cls=_Group,
    add_completion=False,
    no_args_is_help=True,
    help="Monocular pose estimation and relative navigation of a "
    "non-cooperative spacecraft (Sharma & D'Amico).",
)
reproduce_app = typer.Typer(no_args_is_help=True, help="Reproduce the paper's tables and figures.")
app.add_typer(reproduce_app, name="reproduce")
console = Console(stderr=True)


def _fail(exc: Exception, code: int = 2):
    typer.echo(f"error: {' '.join(str(exc).split())}", err=True)  # one line, never wrapped
    raise typer.Exit(code)


def _progress():
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


def _stage_callback(bar):
    """`progress(stage, fraction)` for the library's long jobs: one bar per stage."""
    tasks = {}

    def cb(stage, f):
        if stage not in tasks:
            tasks[stage] = bar.add_task(stage, total=1.0)
        bar.update(tasks[stage], completed=f)

    return cb


@app.command()
def scenarios():
    """List the bundled scenarios."""
    from .simulation.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        typer.echo(f"{name:18s} {sc.description}")


def parse_sets(specs: list[str]) -> dict:
    """`["filter.dynamics=j2", "measurements.lines=6"]` -> with_overrides dict; each value is
    read as a TOML value (numbers, booleans, lists, quoted strings), else as a bare string."""
    import tomllib

    from .errors import ConfigError

    out = {}
    for spec in specs:
        key, sep, raw = spec.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set must be KEY=VALUE (e.g. filter.dynamics=j2), got {spec!r}")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        out[key.strip()] = value
    return out


def parse_outages(specs: list[str]) -> list[list[float]]:
    """`["2500:3100", ...]` -> `[[2500.0, 3100.0], ...]` (s); ConfigError naming a bad one."""
    from .errors import ConfigError

    out = []
    for spec in specs:
        parts = spec.replace(",", ":").split(":")
        try:
            t0, t1 = (float(x) for x in parts)
        except ValueError:
            raise ConfigError(f"--outage must be T0:T1 in seconds, got {spec!r}") from None
        out.append([t0, t1])
    return out


@app.command()
def run(
    scenario: str = typer.Option("roe3", help="bundled scenario name or TOML path"),
    out: Path = typer.Option(None, help="output folder (default runs/<scenario>)"),
    seed: int = typer.Option(None, help="measurement noise seed (default: scenario's)"),
    outage: list[str] = typer.Option(
        [], help="data outage T0:T1 in s, repeatable (added to the scenario's [outages])"
    ),
    set_: list[str] = typer.Option(
        [],
        "--set",
        help="override a scenario field, repeatable: --set filter.attitude_dynamics=euler",
    ),
    images: bool = typer.Option(
        False,
        "--images",
        help="images in the loop: render the truth, "
        "detect and associate edges, initialise from the first image",
    ),
    earth: bool = typer.Option(True, "--earth/--no-earth", help="with --images: Earth in view"),
    clutter: bool = typer.Option(
        False, "--clutter", help="with --images: Earth limb and ground behind the target (stress)"
    ),
    no_eclipse: bool = typer.Option(
        False, "--no-eclipse", help="with --images: light the target in the Earth's shadow too"
    ),
    every: int = typer.Option(0, help="with --images: save the raw frame of every N-th step"),
    contact_sheet: bool = typer.Option(
        True, "--contact-sheet/--no-contact-sheet", help="with --images: write contact_sheet.png"
    ),
    loop_set: list[str] = typer.Option(
        [],
        "--loop-set",
        help="with --images: an image-loop option, repeatable: "
        "--loop-set tracker.track.sigma_px=1.5 (ImageLoopParams, dotted for its groups)",
    ),
):
    """Simulate truth, measurements and the navigation filter; write CSV/JSON/PNG and report.md.

    With --images the filter sees only rendered images (analysis.image_run.run_images)."""
    from .analysis.run import run_scenario
    from .simulation.scenario import load_scenario, with_overrides

    try:
        seed = check_seed(seed, "--seed")
        if out is not None:
            check_output_dir(out, "--out")
        sc = load_scenario(scenario)
        if set_:
            sc = with_overrides(sc, parse_sets(set_))
        if outage:
            extra = parse_outages(outage)
            sc = with_overrides(
                sc, {"outages.intervals_s": [list(iv) for iv in sc.outages.intervals_s] + extra}
            )
        check_run(sc, seed)
        if every < 0:
            raise SpaceposeError(f"--every must be >= 0, got {every}")
        if loop_set and not images:
            raise SpaceposeError("--loop-set needs --images")
        from .navigation.image_loop_params import ImageLoopParams, with_loop_overrides

        params = with_loop_overrides(ImageLoopParams(), parse_sets(loop_set))
        out = check_output_dir(out or Path("runs") / (f"{sc.name}-images" if images else sc.name))
    except SpaceposeError as exc:
        _fail(exc)
    if images:
        from .cli_images import run_images_on

        return run_images_on(
            sc,
            out=out,
            earth="background" if clutter else earth,
            seed=seed,
            every=every,
            contact_sheet=contact_sheet,
            eclipses=not no_eclipse,
            params=params,
        )
    try:
        with _progress() as bar:
            res = run_scenario(sc, out, seed=seed, progress=_stage_callback(bar))
    except FilterDiverged as exc:  # a result, not bad input
        _fail(exc, 1)
    except SpaceposeError as exc:
        _fail(exc)
    s = res.summary
    typer.echo(
        f"{sc.name}: steady-state 3D rms position {s['position_error_m']['rms_3d']:.4f} m, "
        f"attitude {s['attitude_error_deg']['rms_3d']:.3f} deg"
    )
    typer.echo("time split [s]: " + ", ".join(f"{k} {v:.2f}" for k, v in s["runtime_s"].items()))
    typer.echo(f"report: {out / 'report.md'}")
    report_status(s, sc.name)


def report_status(summary: dict, name: str) -> None:
    """Print the summary's status reasons; exit 1 when the result is not backed by
    measurements (status "failed", analysis/evidence.py)."""
    status = summary.get("status", "ok")
    reasons = summary.get("status_reasons", [])
    if status == "failed":
        typer.echo(
            f"error: {name}: result not backed by measurements (summary.json status "
            f'"failed"): {"; ".join(reasons)}',
            err=True,
        )
        raise typer.Exit(1)
    for r in reasons:
        typer.echo(f"warning: {name}: {r}", err=True)


@reproduce_app.command("table4")
def reproduce_table4_cmd(
    out: Path = typer.Option(Path("runs/table4"), help="output folder"),
    seed: int = typer.Option(None, help="noise seed"),
    set_: list[str] = typer.Option(
        [],
        "--set",
        help="override a field of all three scenarios, e.g. "
        "--set filter.attitude_dynamics=constant_rate (the paper's attitude model)",
    ),
):
    """Run ROE 1-3 and write Table 4 beside the paper's values (Markdown and CSV)."""
    from .analysis.table4 import reproduce_table4

    try:
        overrides = parse_sets(set_)
        seed = check_seed(seed, "--seed")
        check_output_dir(out, "--out")
        with _progress() as bar:
            tasks = {}

            def cb(case, stage, f):
                key = f"{case} {stage}"
                if key not in tasks:
                    tasks[key] = bar.add_task(key, total=1.0)
                bar.update(tasks[key], completed=f)

            summaries = reproduce_table4(out, seed=seed, progress=cb, overrides=overrides)
    except FilterDiverged as exc:
        _fail(exc, 1)
    except SpaceposeError as exc:
        _fail(exc)
    for name, s in summaries.items():
        typer.echo(
            f"{name}: {s['position_error_m']['rms_3d']:.4f} m, "
            f"{s['attitude_error_deg']['rms_3d']:.3f} deg"
        )
    typer.echo(f"table: {out / 'table4.md'}")
    for name, s in summaries.items():
        report_status(s, name)


@app.command()
def render(
    out: Path = typer.Option(..., help="PNG file (one frame) or folder (sequence)"),
    scenario: str = typer.Option(None, help="scenario name/TOML: render its truth"),
    time_s: float = typer.Option(None, "--time", help="time in the scenario [s]"),
    every: float = typer.Option(None, help="render a sequence every this many seconds"),
    pose: Path = typer.Option(None, help="pose JSON {q_c_t, t_c_m[, sun_c]} instead"),
    camera: str = typer.Option(None, help="camera preset or JSON (default: scenario's/prisma)"),
    model: str = typer.Option(None, help="model name or file (default: scenario's/tango)"),
    earth: bool = typer.Option(True, "--earth/--no-earth", help="Earth in the background"),
    seed: int = typer.Option(0, help="sensor-noise seed"),
    backend: str = typer.Option("auto", help="auto | gl | numpy"),
):
    """Render camera images with ground-truth labels (PNG + JSON beside it)."""
    try:
        if out.suffix.lower() == ".png":
            check_output_file(out, "--out")
        else:
            check_output_dir(out, "--out")
        if pose is not None:
            from .camera import load_camera
            from .models import load_mesh
            from .render.labels import render_pose_to_files

            p = _read_pose(pose)
            sun = p.get("sun_c", [0.3, -0.4, -0.87])
            _, lab = render_pose_to_files(
                out,
                load_mesh(model or "tango"),
                load_camera(camera or "prisma"),
                p["q_c_t"],
                p["t_c_m"],
                sun,
                None,
                rng=seed,
                backend=backend,
                model=model or "tango",
            )
            if earth:
                console.print("note: --pose renders on black (no orbit given for the Earth)")
            typer.echo(f"wrote {out}")
            return
        if scenario is None:
            raise SpaceposeError("give --scenario (with --time or --every) or --pose")
        if time_s is not None:
            check_number(time_s, "--time", ge=0.0)
        if every is not None:
            check_number(every, "--every", gt=0.0)
        from .analysis.frames import render_scenario
        from .simulation.scenario import load_scenario

        labels = render_scenario(
            load_scenario(scenario),
            out,
            times_s=time_s,
            every_s=every,
            camera=camera,
            model=model,
            earth=earth,
            seed=seed,
            backend=backend,
        )
    except SpaceposeError as exc:
        _fail(exc)
    typer.echo(f"wrote {len(labels)} image(s) with labels to {out}")


def _read_pose(path: Path) -> dict:
    try:
        p = json.loads(Path(path).read_text())
        return {"q_c_t": p["q_c_t"], "t_c_m": p["t_c_m"], **p}
    except FileNotFoundError as exc:
        raise SpaceposeError(f"pose file not found: {path}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise SpaceposeError(f"pose file {path} is not a readable text file: {exc}") from exc
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise SpaceposeError(f"pose file {path} needs JSON with q_c_t and t_c_m: {exc}") from exc


@app.command()
def dataset(
    out: Path = typer.Option(..., help="output folder"),
    n: int = typer.Option(100, help="number of images"),
    camera: str = typer.Option("prisma", help="camera preset or JSON"),
    model: str = typer.Option("tango", help="model name or file"),
    min_range: float = typer.Option(3.0, help="minimum range [m]"),
    max_range: float = typer.Option(30.0, help="maximum range [m]"),
    earth_fraction: float = typer.Option(0.5, help="fraction of images over the Earth"),
    seed: int = typer.Option(0, help="random seed"),
    backend: str = typer.Option("auto", help="auto | gl | numpy"),
):
    """N labelled images of random poses and illuminations (the pose-initialization test set)."""
    from .camera import load_camera
    from .render.labels import make_dataset

    try:
        if n < 1:
            raise SpaceposeError(f"--n must be >= 1, got {n}")
        check_seed(seed, "--seed")
        check_output_dir(out, "--out")
        cam = load_camera(camera)
        with _progress() as bar:
            tasks = []

            def advance(i, tot):  # the bar appears with the first image (not on bad input)
                if not tasks:
                    tasks.append(bar.add_task("rendering", total=tot))
                bar.update(tasks[0], completed=i)

            make_dataset(
                n,
                out,
                cam,
                model,
                (min_range, max_range),
                earth_fraction,
                seed,
                progress=advance,
                backend=backend,
            )
    except SpaceposeError as exc:
        _fail(exc)
    typer.echo(f"wrote {n} images and labels.json to {out}")


@app.command("init")
def init_cmd(
    image: Path = typer.Argument(..., help="grayscale (or colour) image file"),
    camera: str = typer.Option("prisma", help="camera preset (prisma, speedplus) or JSON"),
    model: str = typer.Option("tango", help="model name (tango, tango-speed) or file"),
    out: Path = typer.Option(None, help="write the pose JSON here"),
    debug: Path = typer.Option(
        None,
        help="save intermediate images (gradients, ROI, segments, groups, overlay) in this folder",
    ),
    dark_background: bool = typer.Option(
        False,
        "--dark-background",
        help="space behind the target (no Earth or Moon in view): a pose whose silhouette "
        "leaves the lit target unexplained cannot win (InitParams.dark_background)",
    ),
    pair_confidence: float | None = typer.Option(
        None,
        help="an ambiguous pair (the best pose or its flip) needs this confidence against "
        "every other pose (default: InitParams.pair_min_confidence, 0.99; 0.7 as the image "
        "loop, which tests both poses)",
    ),
):
    """Pose initialization from one image and a wireframe model, with no prior."""
    from dataclasses import replace

    from .analysis.report import write_text_atomic
    from .camera import load_camera
    from .io_atomic import staged_dir
    from .models import load_wireframe
    from .validation import check_input_file
    from .vision.debug import pose_file_dict, save_debug_images
    from .vision.pose_init import InitParams, initialize_pose

    def write_debug(est):
        with staged_dir(debug) as tmp:  # all old or all new
            save_debug_images(str(image), cam, mdl, est, tmp)

    try:
        check_input_file(image, "image")
        if out is not None:
            check_output_file(out, "--out")
        if debug is not None:
            check_output_dir(debug, "--debug")
        cam, mdl = load_camera(camera), load_wireframe(model)
        params = InitParams(dark_background=dark_background)
        if pair_confidence is not None:
            params = replace(params, pair_min_confidence=pair_confidence)
        est = initialize_pose(str(image), cam, mdl, params)
    except AmbiguousPose as exc:  # no pose, but two: written for a filter to start from both
        typer.echo(f"no single pose: {' '.join(str(exc).split())}", err=True)
        doc = {"status": "ambiguous", "reason": str(exc), "hypotheses": list(exc.hypotheses)}
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(out, json.dumps(doc, indent=2))
            typer.echo(f"hypotheses: {out}", err=True)
        else:  # like an answer: the file's text on stdout
            typer.echo(json.dumps(doc, indent=2))
        if debug is not None:
            write_debug(None)
        raise typer.Exit(1) from exc
    except NoPoseFound as exc:
        typer.echo(f"no pose found: {' '.join(str(exc).split())}", err=True)
        if debug is not None:
            write_debug(None)
        raise typer.Exit(1) from exc
    except SpaceposeError as exc:
        _fail(exc)
    pose = pose_file_dict(est)
    text = json.dumps(pose, indent=2)
    if out is not None:  # the pose first: a failing debug folder does not lose it
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out, text)
    if debug is not None:
        write_debug(est)
    typer.echo(
        text
        if out is None
        else f"pose: {out} (confidence {est.confidence:.2f}, reprojection error "
        f"{est.reprojection_error_px:.2f} px, {len(est.alternatives)} alternatives, "
        f"{est.runtime_s:.2f} s)"
    )


@app.command("init-eval")
def init_eval_cmd(
    folder: Path = typer.Argument(
        ..., help="folder of labelled images (labels.json or per-image JSON)"
    ),
    camera: str = typer.Option(
        None, help="camera preset or JSON (default: the folder's camera.json, else prisma)"
    ),
    model: str = typer.Option(
        None, help="model name or file (default: tango-speed for SPEED/SPEED+ labels, else tango)"
    ),
    out: Path = typer.Option(None, help="output folder (default runs/pose_init_eval/<folder>)"),
    limit: int = typer.Option(None, help="only the first N images"),
    background: str = typer.Option(
        "unknown",
        help='"dark": every image has space behind the target (see init --dark-background); '
        '"labels": where its label says there is no Earth (rendered sets); "unknown"',
    ),
):
    """Pose initialization over a labelled folder: per-image E_T, E_R (Table 1 format), success
    rate, SPEED score, runtime; CSV, Markdown and overlays."""
    from .vision.evaluate import evaluate_folder

    try:
        if limit is not None and limit < 1:
            raise SpaceposeError(f"--limit must be >= 1, got {limit}")
        if out is not None:
            check_output_dir(out, "--out")
        res = evaluate_folder(
            folder, camera, model, out_dir=out, limit=limit, background=background
        )
    except SpaceposeError as exc:
        _fail(exc)
    for key in ("all", "without_earth", "with_earth"):
        b = res.summary.get(key)
        if b and b["n_labelled"]:
            prec = "-" if b["precision"] is None else f"{100 * b['precision']:.0f} %"
            speed = "-" if b["mean_speed_score"] is None else f"{b['mean_speed_score']:.4f}"
            typer.echo(
                f"{key}: success {b['n_success']}/{b['n_labelled']}, answered {b['n_found']}, "
                f"precision {prec}, ambiguous {b['n_ambiguous']} (the truth one of the two in "
                f"{b['n_ambiguous_truth_among']}), mean SPEED+ score {speed}, median runtime "
                f"{b['median_runtime_s']:.2f} s"
            )
    typer.echo(f"results: {res.csv_path}\nreport: {res.markdown_path}")


def _register_campaigns():
    from .cli_campaign import register

    register(app, reproduce_app)


_register_campaigns()


def main():  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover - python -m spacepose.cli
    main()


__all__ = ["app"]
