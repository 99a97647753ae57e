"""Navigation from images: the measurement source of the filter run in the image loop.

    nav = ImageNavigator(frames, model, camera, t_s, config, params, observer)
    run = run_filter(truth, model, camera, settings, source=nav, start_by_source=True,
                     monitor=False)

`nav(k, geom, state)` sees only the frame of step k (`frames(k) -> Frame`: an image and the
onboard-predictable Sun angle and illumination), the servicer's own geometry and the filter
state. Per frame it builds the `Quality` the track manager needs (frame usable or why not,
the tracker's figures, the divergence monitor's verdict, the initiation outcome), asks
`track_manager.step` for the next mode and returns its action (Update / Reset / Skip).

- ACQUIRE: `vision.tracker.initialize` on each usable frame (and, with a coasted state, the
  prediction itself validated by `track` with a capped covariance): up to `max_hypotheses`
  pose hypotheses (the answer and its alternatives, flips included) start hypothesis chains.
- INITIATE: each chain tracks its last fix (constant-rate extrapolation, broad covariance) and
  gains a pose fix per usable frame; after `initiate_fixes` fixes it calls
  `navigation.initiation.initiate` (the batch fit of ROE, attitude and rate through the
  filter's dynamics); ok -> a parallel filter; inconsistent -> the oldest fix is dropped; a
  chain whose lines do not fit two frames in a row (or with too few lines for more than
  `max_initiate_gap` frames) is dropped. The first successful initiation resets the
  run to its chain's state (TRACK).
- TRACK with several filters: every filter is propagated and updated with its own `track`
  result; their cumulative log-likelihoods (TrackResult.log_likelihood) are compared and when
  the best leads by `llr_threshold` (or the others lose their track, or after
  `max_hypothesis_frames` frames) one is kept; a rival that wins resets the run (Reset). Each
  resolution is an event (count, time, whether a flip was involved).
- A track is LOST when the monitor (navigation.monitor, fed with the run's UpdateStats) says
  so, after repeated bad frames or when the predicted 1-sigma exceeds `max_sigma_*`; the next
  usable frame starts again in ACQUIRE. `carry_inertia` keeps what the filter learnt of the
  target's inertia across re-initiations.

The observer receives one row per frame (`observer.row(**fields)`, FRAME_COLUMNS of
analysis.frame_record), events (`observer.event(kind, k, t, **info)`) and images
(`observer.image(k, image, segments)`); the default observer discards them.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from scipy.stats import chi2 as chi2_dist

from ..camera import Camera
from ..errors import InputError, SpaceposeError
from ..simulation.camera_feed import frame_condition
from ..vision.groups import model_symmetries, symmetry_residual
from ..vision.tracker import (
    Detections,
    PoseHypothesis,
    detect,
    detection_roi,
    detections_in_box,
    initialize,
    pose_distance,
    track,
)
from .hypotheses import (
    Chain,
    HypothesisSet,
    extrapolate,
    pose_fix,
    symmetric_pose,
)
from .image_loop_params import ImageLoopParams, NullObserver, with_loop_overrides
from .initiation import initiate
from .mekf import (
    FilterConfig,
    FilterState,
    ServicerGeometry,
    UpdateStats,
    carry_inertia,
    pose_covariance_camera,
    predicted_pose,
    scale_kinematic_covariance,
)
from .monitor import TrackMonitor, monitor_update, nis_verdict
from .parallel_filters import ParallelFilters
from .track_manager import (
    Mode,
    ModeState,
    Quality,
    Reset,
    Skip,
    Update,
    cluttered,
    nis_jump,
    step,
)

_NIS_BASELINE_FRAMES = 10  # ordinary frames whose median mean NIS is the jump test's baseline
_NIS_BASELINE_MIN = 5  # fewer: no baseline yet, no jump test

__all__ = [
    "CONFIRM",
    "ImageLoopParams",
    "ImageNavigator",
    "NullObserver",
    "symmetric_pose",
    "with_loop_overrides",
]

CONFIRM = "confirm"  # reported mode: TRACK with unresolved parallel filters (not tracking)


def _searched_fraction(roi, camera: Camera) -> float:
    """The fraction of the frame that the line detection searched (1.0: all of it)."""
    if roi is None:
        return 1.0
    u0, v0, u1, v1 = roi
    return (u1 - u0) * (v1 - v0) / float(camera.width * camera.height)


class ImageNavigator(ParallelFilters):
    """Measurement source `nav(k, geom, state) -> action` of `analysis.run.run_filter` from
    images (module docstring). `initializer` replaces `vision.initialize_pose` and `initiator`
    `navigation.initiation.initiate` (same signatures); `mode`: the first mode (TRACK for a run
    started from a trusted state); `inertia_prior` (`navigation.inertia.InertiaPrior`) is
    required when `config` estimates the inertia with the Euler model (InputError otherwise):
    every (re-)initiation starts from it."""

    def __init__(
        self,
        frames: Callable,
        model,
        camera: Camera,
        t_s,
        config: FilterConfig,
        params: ImageLoopParams = ImageLoopParams(),
        observer=None,
        initializer: Callable | None = None,
        initiator: Callable | None = None,
        inertia_prior=None,
        mode: Mode = Mode.ACQUIRE,
    ):
        if config.estimates_inertia and inertia_prior is None:
            # a re-initiation after a lost track starts from the fixes alone and needs it
            raise InputError("ImageNavigator with filter.estimate_inertia needs an inertia_prior")
        self.frames = frames
        self.model = model
        self.camera = camera
        self.t_s = np.asarray(t_s, float)
        dt = np.diff(self.t_s)
        self.interval_s = float(np.median(dt)) if len(dt) else 1.0
        self.config = config
        self.p = params
        self.tp = params.tracker
        # the filter updates' association: with the rival-detection test
        tr = replace(self.tp.track, rival_offset_px=params.update_rival_offset_px)
        self.tp_update = replace(self.tp, track=tr)
        self.mp = params.manager
        self.checks = params.checks(camera)
        self.obs = observer if observer is not None else NullObserver()
        self.initializer = initializer
        self.initiator = initiator or initiate
        self.inertia_prior = inertia_prior
        c_sym, syms = model_symmetries(model)
        self.symmetry_centre = np.asarray(c_sym, float)
        self.symmetries = [
            (
                np.asarray(A, float),
                symmetry_residual(model, A) if params.rival_asymmetry else None,
            )
            for A, proper in syms
            if proper
        ]
        self.mode = ModeState(Mode(mode))
        self.chains: list[Chain] = []
        self.bank: HypothesisSet | None = None
        self.monitor = self._new_monitor()
        self.modes: list[tuple[int, str]] = []  # (step, mode after the frame)
        self.acquired = False
        self.since_init = 10**9
        self.counts = dict.fromkeys(
            (
                "init_attempts", "init_failures", "initiations", "initiation_failures",
                "lost_events", "hypothesis_sets", "hypotheses_resolved", "flips_resolved",
                "switches", "reacquisitions", "ambiguous_sets", "symmetric_rivals", "merged",
                "faded_updates", "correlated_initiations",
            ),
            0,
        )  # fmt: skip
        self.resolutions: list[dict] = []
        self._row = None
        self._t_return = None
        self._ambiguous = False  # the last frame's hypothesis set was declared ambiguous
        self._low_score = None  # the lead's summed track score when it said lost
        self.scores: list[float] = []  # the lead's last track scores (TrackResult)
        self._in_glint = False  # the last TRACK frame was cluttered (`_cluttered`)
        self._ratios: list[float] = []  # ratios of the track's last ordinary TRACK frames
        self._nis: list[float] = []  # mean NIS of the track's last ordinary frames (`_nis_jump`)
        self._nis_run = 0  # suspect frames in a row (`_nis_jump`)
        self._prev_used = False  # the last frame was an update (or a suspect frame after one)
        self._pred = None  # (state, geom, q_c_t, t_c, P_pose) of this frame (`_prediction`)

    # ---- the source -----------------------------------------------------------------------
    def __call__(self, k: int, geom: ServicerGeometry, state: FilterState | None):
        t_call = time.perf_counter()
        self._pred = None  # this frame's prediction (`_prediction`)
        if self._row is not None and self._t_return is not None:
            self._row["filter_ms"] = 1e3 * (t_call - self._t_return)
        t = float(self.t_s[k])
        row = self.obs.row(k=k, t_s=t, mode=self.mode.mode.value)
        frame = self.frames(k)
        row.update(illumination=frame.illumination, sun_angle_deg=frame.sun_angle_deg)
        why = frame_condition(frame, self.checks)
        det = None
        if frame.image is not None:
            row["render_ms"] = 1e3 * frame.timings_s.get("render", float("nan"))
        if why is None:
            try:
                det = detect(
                    frame.image, self.camera, self.tp, frame.sun_c, frame.earth_in_view is False,
                    self._detection_roi(geom, state),
                )  # fmt: skip
                row.update(detect_ms=1e3 * det.seconds, n_detected=len(det),
                           searched_fraction=_searched_fraction(det.roi, self.camera))  # fmt: skip
            except (SpaceposeError, ValueError) as exc:
                why = "vision_error"
                row["init_result"] = type(exc).__name__
        before = self.mode.mode
        quality, segs = self._quality(k, t, geom, state, frame, why, det, row)
        self.mode, action = step(self.mode, quality, self.mp)
        self._after(k, t, geom, state, before, quality, action, row)
        if frame.image is not None:
            self.obs.image(k, frame.image, segs)
        row["mode"] = self.reported_mode
        row["status"] = (
            "update"
            if isinstance(action, Update)
            else "reset"
            if isinstance(action, Reset)
            else action.reason
        )
        self.modes.append((k, self.reported_mode))
        self._row = row if isinstance(action, Update) else None
        self._prev_used = isinstance(action, Update) or (
            isinstance(action, Skip) and action.reason == "nis_jump"
        )
        self._t_return = time.perf_counter()
        return action

    def _prediction(self, geom, state):
        """(q_c_t, t_c, P_pose) of `state` at this frame (`predicted_pose`,
        `pose_covariance_camera`), computed once per call of the source."""
        if self._pred is None or self._pred[0] is not state or self._pred[1] is not geom:
            q, tc = predicted_pose(state, geom)
            self._pred = (state, geom, q, tc, pose_covariance_camera(state, geom))
        return self._pred[2:]

    def _detection_roi(self, geom, state):
        """Where to search the frame for lines (`vision.tracker.detection_roi`): around the
        prediction while tracking one hypothesis; the whole frame to acquire, initiate, or
        while parallel hypotheses (a flip's lines elsewhere) are open, or when off."""
        p = self.p
        if (
            p.detect_roi_pad_px <= 0
            or state is None
            or self.bank is not None
            or self.mode.mode not in (Mode.TRACK, Mode.COAST)
        ):
            return None
        q, tc, P = self._prediction(geom, state)
        return detection_roi(self.model, self.camera, q, tc, P, p.detect_roi_pad_px,
                             p.detect_roi_max_area)  # fmt: skip

    def _new_monitor(self) -> TrackMonitor:
        """The divergence monitor of a new track. With nis_innovations "tracker" its
        time-averaged NIS test weighs the tracker's associations (`_track`, `assoc_nis`)
        instead of the filter's accepted scalars."""
        c = self.p.monitor
        if self.p.nis_innovations == "filter":
            return TrackMonitor(c)
        self.assoc_nis = deque(maxlen=max(c.nis_window, 1))
        return TrackMonitor(replace(c, nis_window=0))

    def updated(self, t: float, stats: UpdateStats) -> None:
        """The run's UpdateStats of an update this source asked for (the monitor's input; the
        updates whose prior the fading-memory test inflated are counted)."""
        monitor_update(self.monitor, t, stats.used, stats.n_rejected, stats.nis)
        self.counts["faded_updates"] += int(stats.fading > 1.0)

    # ---- quality of the frame, by mode -----------------------------------------------------
    def _quality(self, k, t, geom, state, frame, why, det, row):
        m = self.mode.mode
        if m in (Mode.ACQUIRE, Mode.LOST):
            return self._acquire(k, t, geom, state, frame, why, det, row), None
        if m is Mode.INITIATE:
            return self._initiate(k, t, geom, state, why, det, row), None
        return self._track(k, t, geom, state, why, det, row, frame)

    def _init_params(self, frame):
        """The tracker's parameters with what the servicer knows of this frame for pose
        initialization: space behind the target (`Frame.earth_in_view` False: a pose whose
        silhouette leaves the lit target unexplained cannot win) and the Sun direction (a pose
        showing sunlit faces where the image is dark cannot win); InitParams.dark_background,
        sun_c."""
        kw = {}
        if frame.earth_in_view is False:
            kw["dark_background"] = True
        if frame.sun_c is not None and self.p.init_with_sun:
            kw["sun_c"] = tuple(float(x) for x in frame.sun_c)
        return replace(self.tp, init=replace(self.tp.init, **kw)) if kw else self.tp

    def _acquire(self, k, t, geom, state, frame, why, det, row) -> Quality:
        self.chains = []
        if why is not None:
            return Quality(frame=why)
        self.since_init += 1
        hyps: list[PoseHypothesis] = []
        if not self.acquired or self.since_init >= self.p.init_every:
            self.since_init = 0
            self.counts["init_attempts"] += 1
            out = initialize(
                frame.image, self.camera, self.model, self._init_params(frame), det,
                self.initializer,
            )  # fmt: skip
            row.update(init_ms=1e3 * out.seconds, init_result=out.reason)
            if not out.hypotheses:
                self.counts["init_failures"] += 1
            hyps = list(out.hypotheses)
        # the initialiser's covariance (its dense fit's) is optimistic (pose-init NEES ~9 for 6
        # on renders, docs/pose_init.md): the hypothesis sigma of TrackerParams is added
        floor = self.tp.init_covariance
        chains = [
            Chain([pose_fix(t, h.q_c_t, h.t_c, h.cov + floor, geom)], h.flip, h.rank) for h in hyps
        ]
        pred = self._prediction_fix(t, geom, state, det)
        if pred is not None and not any(self._same(pred, c.fixes[0]) for c in chains):
            chains.append(Chain([pred], rank=len(chains), prior=state))
        if chains:
            n_lines = [h.fit.n_associated for h in hyps if h.fit is not None]
            row["n_associated"] = n_lines[0] if n_lines else ""
        self.chains = chains
        return Quality(hypotheses=len(chains))

    def _prediction_fix(self, t, geom, state, det: Detections | None):
        """The coasted prediction as a pose fix: tracked with its covariance capped at
        reacquire_sigma_*, valid like a hypothesis."""
        if state is None or det is None:
            return None
        q, tc, P = self._prediction(geom, state)
        sig = np.sqrt(np.clip(np.diag(P), 1e-30, None))
        f = min(
            1.0,
            self.p.reacquire_sigma_pos_m / float(sig[:3].max()),
            math.radians(self.p.reacquire_sigma_att_deg) / float(sig[3:].max()),
        )
        res = track(det, q, tc, P * f * f, self.camera, self.model, self.tp)
        if not res.valid_fix(self.tp):
            return None
        return self._fix(t, res, geom)

    def _fix(self, t, res, geom):
        """A pose fix from a track result: its refined pose with the covariance of its lines
        alone, scaled by the fit (`TrackResult.lines_fix`: the prediction's information taken
        out, so that the batch of the initiation does not count it once per fix), plus the
        floor fix_floor_sigma_* (model and detection biases the line noise does not describe)
        and, with `fix_jackknife`, the jackknife covariance over its lines (how much the pose
        rests on single lines, `TrackResult.jackknife_covariance`)."""
        q, tc, cov = res.lines_fix(self.p.fix_prior_weight)
        if self.p.fix_jackknife:
            cov = cov + res.jackknife_covariance(self.p.fix_prior_weight)
        return pose_fix(t, q, tc, cov + self._floor(), geom)

    def _floor(self) -> np.ndarray:
        s = np.r_[[self.p.fix_floor_sigma_pos_m] * 3, [self.p.fix_floor_sigma_att_deg] * 3]
        s[3:] = np.deg2rad(s[3:])
        return np.diag(s * s)

    def _same(self, a, b) -> bool:
        ang, d = pose_distance(a.q_c_t, a.t_c, b.q_c_t, b.t_c)
        return ang < self.p.agree_deg and d < self.p.agree_m

    def _fix_covariance(self) -> np.ndarray:
        s = np.r_[[self.p.fix_sigma_pos_m] * 3, [math.radians(self.p.fix_sigma_att_deg)] * 3]
        return np.diag(s * s)

    def _initiate(self, k, t, geom, state, why, det, row) -> Quality:
        if why is not None:
            return Quality(frame=why, hypotheses=len(self.chains))
        best = None
        alive, notes = [], []
        results = []
        for c in self.chains:
            q, tc = extrapolate(c.fixes, t)
            last = c.post_cov if c.post_cov is not None else c.fixes[-1].cov
            P = self._fix_covariance() + np.asarray(last, float)
            results.append(track(det, q, tc, P, self.camera, self.model, self.tp))
        valid = [r.valid_fix(self.tp, self.p.fix_max_rms_px) for r in results]
        for c, res, ok in zip(self.chains, results, valid, strict=True):
            notes.append(f"{res.n_associated}/{res.refined_rms_px:.1f}px")
            row["init_result"] = "fixes (lines/rms): " + " ".join(notes)
            c.ll += res.log_likelihood  # every chain, every usable frame: a fair comparison
            if not ok:
                # a frame no chain explains says nothing about them: a poor frame (at most
                # max_initiate_gap in a row); one that another chain explains is a miss (two
                # in a row drop the chain)
                poor = not any(valid) or res.n_associated < self.tp.init_min_lines
                c.poor = c.poor + 1 if poor else 0
                c.misses = 0 if poor else c.misses + 1
                if c.misses < 2 and c.poor <= self.mp.max_initiate_gap:
                    alive.append(c)
                continue
            c.misses = c.poor = 0
            c.fixes.append(self._fix(t, res, geom))
            c.post_cov = res.fix_covariance() + self._floor()  # the chain's own tracking
            alive.append(c)
            row["n_associated"] = max(int(row.get("n_associated") or 0), res.n_associated)
            if len(c.fixes) < self.p.initiate_fixes:
                continue
            fixes = c.fixes[-self.p.initiate_fixes :]
            prior = c.prior if c.prior is not None and c.prior.t <= fixes[0].t else None
            ini = self._batch(fixes, prior)
            if ini.ok:
                c.state = carry_inertia(ini.state, state)
                if best is None or c.ll > best[0].ll:
                    best = (c, ini)
            else:
                self.counts["initiation_failures"] += 1
                self.obs.event("initiation_rejected", k, t, reason=ini.reason, chi2=ini.chi2)
                c.fixes.pop(0)
        self.chains = alive
        if best is None:
            return Quality(hypotheses=len(alive))
        for o in alive:  # the others join the parallel filters with the fixes they have
            if o.state is None and len(o.fixes) >= 3:
                r = self._batch(o.fixes, None)
                o.state = carry_inertia(r.state, state) if r.ok else None
        c, ini = best
        alive += self._symmetric_rivals(c, alive, state)
        self.chains = alive
        ini = replace(ini, state=c.state)  # with the inertia carried over
        row["init_result"] = f"initiated: chi2 {ini.chi2:.1f} / {ini.dof}"
        return Quality(hypotheses=len(alive), initiation=ini)

    def _batch(self, fixes, prior):
        """The initiator on these fixes; with `correlated_fixes`, a batch whose residual
        chi-square falls below the lower `correlated_fixes_probability` quantile of its dof
        (the fixes agree far better than their covariance says: each was refined from the
        chain's own extrapolation, their errors are correlated) has the covariance of its ROE,
        attitude and rate scaled by the number of fixes (their information counted once)."""
        ini = self.initiator(fixes, self.config, prior, self.inertia_prior)
        if not (ini.ok and self.p.correlated_fixes and ini.dof > 0):
            return ini
        if ini.chi2 >= chi2_dist.ppf(self.p.correlated_fixes_probability, ini.dof):
            return ini
        self.counts["correlated_initiations"] += 1
        return replace(ini, state=scale_kinematic_covariance(ini.state, float(len(fixes))))

    def _track(self, k, t, geom, state, why, det, row, frame):
        self._ambiguous = False
        self._low_score = None
        q, tc, P = self._prediction(geom, state)
        sig = np.sqrt(np.clip(np.diag(P), 0, None))
        sp, sa = float(sig[:3].max()), math.degrees(float(sig[3:].max()))
        row.update(sigma_pos_m=sp, sigma_att_deg=sa)
        uncertain = sp > self.p.max_sigma_pos_m or sa > self.p.max_sigma_att_deg
        if why is not None:
            self._coast_rivals(t, geom)
            return Quality(frame=why, monitor_lost=self.monitor.lost), None
        res = track(det, q, tc, P, self.camera, self.model, self.tp_update)
        a = res.association
        row.update(
            n_model=a.n_model,
            n_associated=len(a),
            rms_px=a.rms_distance_px,
            mean_nis=a.mean_nis,
            associate_ms=1e3 * res.seconds,
            **{f"rejected_{r}": c for r, c in a.rejected.items()},
        )
        in_box = detections_in_box(det, self.model, q, tc)
        row["n_detected_in_box"] = in_box
        if self._cluttered(in_box / max(res.n_model, 4)):
            # a glint on the solar cells or MLI floods the target with segments: any match in
            # the gates is likely clutter, so the frame is not used (coast)
            self._coast_rivals(t, geom)
            return Quality(frame="cluttered", monitor_lost=self.monitor.lost), None
        if self.p.nis_innovations == "tracker" and len(a) >= self.mp.min_lines:
            self.assoc_nis.append(self._nis_epoch(a))
            nis_verdict(self.monitor, t, self.assoc_nis, self.p.monitor)
        if self._nis_jump(a):
            # the lines' errors jumped against their own recent level: biased lines (a glint's
            # onset), not used; the divergence monitor above has seen them (a state error that
            # persists is taken after nis_jump_frames, and said lost by the monitor). No rival
            # to coast: the test runs only without open hypotheses
            return Quality(frame="nis_jump", monitor_lost=self.monitor.lost), None
        switch, ambiguous = self._hypothesis_test(k, t, geom, det, res, frame)
        row["track_score"] = res.log_likelihood
        n = self.p.score_frames
        self.scores = (self.scores + [res.log_likelihood])[-n:] if n > 0 else []
        low = n > 0 and len(self.scores) == n and sum(self.scores) < self.p.min_track_score
        meas = self._measurements(res, det) if len(a) else None
        quality = Quality(
            lines=len(a),
            mean_nis=a.mean_nis,
            measurements=meas,
            too_uncertain=uncertain,
            monitor_lost=self.monitor.lost or ambiguous or low,
            switch=switch,
        )
        self._ambiguous = ambiguous
        self._low_score = sum(self.scores) if low and not ambiguous else None
        return quality, (np.hstack([a.uv1, a.uv2]) if len(a) else None)

    def _cluttered(self, ratio: float) -> bool:
        """Whether a TRACK frame with `ratio` detected segments in the target's box per visible
        model line is cluttered (ImageLoopParams.clutter_factor): above the factor, or, after
        a cluttered frame, until the ratio falls to clutter_release_factor (a Schmitt trigger:
        a glint's tail under the factor still biases the lines), unless parallel hypotheses
        are open."""
        p = self.p
        # an open hypothesis set takes the tail's frames: its track score is what ends a wrong
        # set (seed 1004: skipped, the set lived on and was resolved for a wrong rival)
        release = p.clutter_factor if self.bank is not None else p.clutter_release_factor
        base = float(np.median(self._ratios)) if len(self._ratios) >= 5 else None
        hold = p.clutter_hold_jump if self.bank is None else 0.0
        self._in_glint = cluttered(
            ratio, self._in_glint, p.clutter_factor, release, base, p.clutter_jump_factor, hold
        )
        if not self._in_glint:
            self._ratios = [*self._ratios, float(ratio)][-int(p.clutter_baseline_frames) :]
        return self._in_glint

    def _nis_jump(self, a) -> bool:
        """Whether this TRACK frame's associations `a` are suspect (`track_manager.nis_jump`,
        ImageLoopParams.nis_jump_*): only right after an update (a coast or a gap grows the
        state's error, and the frame after it must correct it), with at least min_lines lines
        and no hypotheses open (their track scores need every frame). After nis_jump_frames
        suspect frames in a row the NIS is taken as a state error: the frames are used until
        one is back under the test. Only such ordinary frames join the baseline."""
        p = self.p
        if self.bank is not None or len(a) < self.mp.min_lines or not np.isfinite(a.mean_nis):
            self._nis_run = 0
            return False
        nis = float(a.mean_nis)
        base = float(np.median(self._nis)) if len(self._nis) >= _NIS_BASELINE_MIN else None
        high = nis_jump(nis, base, p.nis_jump_factor, p.nis_jump_floor)
        if high and self._nis_run >= int(p.nis_jump_frames):
            return False  # persistent: a state error, taken until the NIS is back down
        if high and self._prev_used:
            self._nis_run += 1
            return True
        if not high:
            self._nis_run = 0
            self._nis = [*self._nis, nis][-_NIS_BASELINE_FRAMES:]
        return False

    def _nis_epoch(self, a) -> tuple:
        """The NIS test's epoch of a frame's associations `a`: (lines, 0, summed NIS, scalars),
        the NIS at one frame's end-point noise (ImageLoopParams.frame_line_sigma_px: the white
        noise and the persistent offset's variance); a line's NIS is the mean of its 2
        scalars."""
        nis = a.nis_at(self.p.frame_line_sigma_px(self.tp.track.sigma_px))
        return (len(a), 0, 2.0 * float(np.sum(nis)), 2 * len(a))

    def _measurements(self, res, det: Detections):
        """The frame's line measurements for the filter, with the end-point noise
        ImageLoopParams.filter_line_sigma_px (TrackParams.sigma_px with the lines' persistent
        offset at the frame interval)."""
        sigma = self.p.filter_line_sigma_px(self.tp.track.sigma_px, self.interval_s)
        meas = res.measurements(det.camera, sigma)
        if not self.p.filter_exclude_tags or not len(meas):
            return meas
        tags = np.asarray(self.model.edge_tags, dtype=object)
        e = np.asarray(meas.edge_index, int)
        keep = (e < 0) | ~np.isin(tags[np.clip(e, 0, None)], list(self.p.filter_exclude_tags))
        return meas.subset(keep)

    # ---- bookkeeping after the manager's step ----------------------------------------------
    def _after(self, k, t, geom, state, before, quality, action, row):
        m = self.mode.mode
        if isinstance(action, Reset) or m is not Mode.TRACK:
            self.scores = []
        if m not in (Mode.TRACK, Mode.COAST):
            self._in_glint = False
            self._ratios = []
        if isinstance(action, Reset) or m not in (Mode.TRACK, Mode.COAST):
            self._nis = []
            self._nis_run = 0
        if isinstance(action, Reset):
            self.monitor = self._new_monitor()
            self.acquired = True
            if before is Mode.INITIATE:
                self._start_bank(k, t, geom, quality)
            else:
                self.obs.event("switched", k, t)
        if m is Mode.LOST and before is not Mode.LOST:
            self.counts["lost_events"] += 1
            reason = self.monitor.reason if quality.monitor_lost else action.reason
            if self._ambiguous:
                reason = "hypotheses ambiguous (lines and edges disagree)"
            elif self._low_score is not None:
                reason = (
                    f"track score {self._low_score:.1f} < {self.p.min_track_score:g} over "
                    f"{self.p.score_frames} frames (no better than clutter)"
                )

            elif quality.too_uncertain:
                reason = f"predicted sigma {row.get('sigma_pos_m', 0):.2f} m"
            elif not quality.monitor_lost and quality.lines < self.mp.min_lines:
                reason = f"{self.mp.lost_after} frames with < {self.mp.min_lines} lines"
            elif not quality.monitor_lost:
                reason = f"{self.mp.nis_frames} frames with NIS > {self.mp.nis_threshold:g}"
            self.obs.event("lost", k, t, reason=reason)
            self.bank = None
            self.chains = []
            self.since_init = 10**9
        if m is Mode.INITIATE and before in (Mode.ACQUIRE, Mode.LOST):
            self.obs.event("acquired", k, t, hypotheses=len(self.chains))
            if any(c.prior is not None for c in self.chains):
                self.counts["reacquisitions"] += 1
        if m is Mode.ACQUIRE and before is Mode.INITIATE:
            self.chains = []

    @property
    def reported_mode(self) -> str:
        """The mode of the outputs: "confirm" while parallel filters are unresolved (the
        track's attitude is not confirmed: not tracking), also through a coast, else the track
        manager's."""
        if self.mode.mode in (Mode.TRACK, Mode.COAST) and self.bank is not None:
            return CONFIRM
        return self.mode.mode.value

    @property
    def bank_size(self) -> int:
        return 0 if self.bank is None else len(self.bank.chains)
