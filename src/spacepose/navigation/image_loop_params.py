"""Options of the image loop (`navigation.image_nav.ImageNavigator`) and its null observer."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass, replace

from ..camera import Camera
from ..errors import InputError
from ..simulation.camera_feed import FrameChecks, half_fov_diagonal_deg
from ..vision.tracker import TrackerParams
from .mekf import FilterConfig
from .monitor import MonitorConfig
from .track_manager import ManagerParams

__all__ = ["ImageLoopParams", "NullObserver", "gauss_markov_white", "with_loop_overrides"]


@dataclass(frozen=True)
class ImageLoopParams:
    """Image-in-the-loop options (the defaults are the tuned values of docs/images_loop.md).

    tracker: detection, association, pose initialisation and validation (TrackerParams);
    manager: the track manager's lost-track rules (ManagerParams); monitor: the divergence
        monitor of every track (MonitorConfig; here with the time-averaged NIS test over the
        last 5 updates at a 1e-3 false-alarm probability: a track whose innovations its own
        covariance does not explain is lost); nis_innovations: whose innovations that test
        weighs: "tracker" (every line the tracker associated, at the prediction and its
        covariance: also the lines the filter's gate would reject, which a wrong pose
        produces) or "filter" (the scalars the filter's update accepted; on the development
        and 201-210 seeds it left 33 wrong samples where "tracker" left 9); frames: when a
        frame is unusable (FrameChecks; half_fov_deg None: from the camera).
    line_bias_sigma / line_bias_tau_s: the one-frame range error of the detected lines as a
        first-order Gauss-Markov process (fraction of the range, correlation time): the range
        of a one-frame fit at the true pose wanders by -4 to +10 mm at 3.6 m over ~10 s
        (docs/images_loop.md). The filter takes it as the range-scale error common to the
        lines of each update (FilterConfig.line_scale_sigma) at its white-equivalent level
        `line_scale_sigma(interval_s)`, so that the rate it infers from many frames is not
        over-confident; sigma 0 = off (with 0.001 the range 3-sigma of development seed 203
        grew 1.3x and its samples beyond 3 sigma went from 45 to 44; seed 101 then kept a
        wrong track 53 samples that the NIS test had ended: not kept).
    detect_roi_pad_px / detect_roi_max_area: while tracking one hypothesis, lines are detected
        only in the box of the model projected at the prediction, padded by this plus the
        prediction's 3-sigma image motion (`vision.tracker.detection_roi`, clipped to the
        frame); the whole frame when that box would cover more than this fraction of it (1:
        never), to acquire, to initiate and with parallel hypotheses open (pad 0: always the
        whole frame). The lines outside it are outside every gate, and those inside are found
        as on the whole frame (`tests/test_tracker.py`).
    max_sigma_pos_m / max_sigma_att_deg: predicted 1-sigma (largest axis) above either -> lost
        (the linearised update is not trusted that far from its prediction).
    reacquire_sigma_pos_m / reacquire_sigma_att_deg: in ACQUIRE with a coasted state, the
        prediction is a hypothesis too, tracked with its covariance capped at these.
    init_every: in ACQUIRE after a lost track, the initialiser runs every that many usable
        frames (the first acquisition: every usable frame).
    init_with_sun: pose initialization is told the Sun direction (`Frame.sun_c`,
        `InitParams.sun_c`): a pose that shows sunlit faces where the image is dark cannot
        win; with `Frame.earth_in_view` False it is told the background is dark too.
    initiate_fixes: pose fixes per track initiation; fix_sigma_pos_m / fix_sigma_att_deg: added
        to the last fix's covariance for the fix-to-fix tracking prediction; fix_max_rms_px: a
        tracked fix is valid up to this RMS (its covariance scaled, TrackResult.fix_covariance);
        fix_prior_weight: a fix's covariance is its lines' alone (TrackResult.lines_fix), with
        this weight of the prediction's information kept (directions the lines leave free get
        1/sqrt(weight) = 5 times the prediction's sigma);
        fix_floor_sigma_pos_m / fix_floor_sigma_att_deg: added to every fix's covariance (biases
        of the model and the detector that the line noise does not describe); fix_jackknife:
        the jackknife covariance over the fix's lines is added too (a fix that rests on one
        line of six is as uncertain as leaving that line out says). Off: it ended roe3 seed
        1702's over-confident initiation but let seed 2504's wider hypothesis set resolve
        for a wrong flip (57 silent wrong samples; docs/images_loop.md, "A wrong match
        absorbed by the first update").
    update_rival_offset_px: `TrackParams.rival_offset_px` (the rival-detection test) in the
        association of the filter's updates (the track and its parallel filters); 0 = off,
        the default: tried, it ended a wrong first track held by a cell gap (intermediate_axis_b
        seed 3602) but kept a wrong flip's misfitting lines from the NIS test (tumble_c seed
        3702: 72 silent wrong samples instead of 9; docs/images_loop.md, "Rival
        detections"). The pose fixes of acquisition and initiation keep the tracker's own:
        they are refined in wide gates, where the test drops the lines a fix needs (tumble_c:
        the first track 22 frames after the first lit one instead of 4).
    llr_threshold / min_hypothesis_frames / max_hypothesis_frames: parallel filters are resolved
        after at least min frames by the two tests below (or when the others lost their
        track); after max frames the set is ambiguous. hypothesis_gap_s: when more than this
        passes between two frames of the test (a coast: clutter, Sun in view), the count of
        frames for the minimum starts again (the sums and the count for the maximum are
        kept), so that the set is not resolved on the first
        frames after a coast, whose wide gates may have caught clutter (0 = off). On roe3
        with the Earth behind the target (seed 1307) a set open across a 34 s glint was
        resolved 2 frames after it, on an update that had moved the range 0.4 m off: 2 silent
        wrong samples before the NIS monitor said lost (docs/images_loop.md).
    edge_margin / edge_veto / edge_min_px: the parallel filters are also weighed on the image
        edges where each rival's pose differs from the lead's (`vision.tracker.discriminate`,
        Sun-aware, summed over the frames; a margin counts once the discriminative length
        reaches edge_min_px reference pixels). The two tests must agree: a set is resolved for
        the hypothesis that leads by llr_threshold on the lines and by edge_veto on the
        edges, or that leads by edge_margin on the edges and is not behind by
        llr_threshold on the lines (or the only one left); the veto is below the margin, an
        indifference zone as in a sequential test. On the lines, the winner needs the edges
        on its side beyond that zone too: a rival displaces the lead only with its edge margin
        measured and at least edge_veto, and the lead keeps its place only with every rival's
        margin measured and at most -edge_veto (where the edges cannot tell a pose from its
        flip, neither can the lines: both differ on the same parts). A set still unresolved after
        max_hypothesis_frames is ambiguous: the track is declared lost (no answer beats a
        wrong one); until it is resolved the samples are marked "confirm" (not tracking).
    agree_deg / agree_m: two hypotheses closer than both are the same.
    clutter_factor: in TRACK a frame with more detected segments inside the predicted target's
        box than this many times its visible model lines is "cluttered" (a glint on the solar
        cells floods it with segments; gated matches there are likely clutter): not used, the
        filter coasts (the predicted 1-sigma limit still ends a long coast); 0 = off. The
        default 50 is above the busiest ordinary frames measured on roe3 (MLI texture, the
        Earth behind the target: up to 40 segments per visible model line) and below a glint's
        (50-150); docs/images_loop.md has the measurement (the filter's 3-sigma bounds hold
        through the glints only with it).
    clutter_release_factor: after a cluttered frame the following TRACK frames stay cluttered
        until their ratio falls to this factor (hysteresis; >= clutter_factor = none), except
        while parallel hypotheses are open (their track score needs those frames): a glint's
        tail at 35-49 segments per line, under clutter_factor, moved the attitude 1 deg off a
        0.1 deg sigma; away from glints the ratio is above 30 in ~8 % of the frames.
    clutter_jump_factor: a TRACK frame above clutter_release_factor is cluttered too when its
        ratio is more than this many times the median ratio of the track's last ordinary frames
        (`clutter_baseline_frames` of them, at least 5; 0 = off): on roe2 (5 m) a glint raised
        the ratio from ~1.7 to 35-47 for 35 s, under clutter_factor, the lines biased to 1.5 px
        RMS and the track was lost at the same time in most seeds; roe3's busiest ordinary
        frames (30-40 over a median of ~20) stay under it.
    clutter_baseline_frames: the ordinary TRACK frames whose median ratio is the baseline.
    clutter_hold_jump: after a cluttered frame (no hypotheses open) the frames also stay
        cluttered while their ratio is above this many times the baseline, even under
        clutter_release_factor (0 = off): on roe2 a glint's flood stayed at ~300 segments
        while the visible model lines rose from 8 to 12, so the ratio fell to 26.5, 16x the
        baseline, and the frames were used with their lines 1.6-2.3 px off.
    nis_jump_factor / nis_jump_floor / nis_jump_frames: in TRACK with no hypotheses open, a
        frame right after an update whose lines' mean NIS at the prediction is above the floor
        and above the factor times the median of the track's last 10 ordinary frames is not
        used (status "nis_jump", the filter coasts; with nis_innovations "tracker" the
        divergence monitor still sees it), at
        most nis_jump_frames in a row: a jump that lasts longer is a state error, and the
        frames are used until one is back under the test (`track_manager.nis_jump`); factor 0
        = off. On
        tumble_c a glint's onset biased the lines to 1.0-1.4 px for 3-4 frames (mean NIS
        0.9-1.7 against a baseline of 0.1-0.25) while the segment count stayed under
        clutter_factor, and the updates pulled the attitude 0.3-0.7 deg off under a 0.15-0.3
        deg sigma before the glint was coasted (docs/images_loop.md: 133 instead of 202
        samples beyond 3 sigma over six runs).
    symmetric_rivals: every initiation also starts, as parallel filters, the initiated
        chain's fixes under each proper approximate symmetry of the model
        (`vision.groups.model_symmetries`; Tango: 180 deg about its z axis), also when
        another chain holds that pose (it may be a poor initiation of it: tumble_c seed 3702,
        11 deg off where the mapped fixes were 1 deg off); a rival that converges within
        agree_deg / agree_m of the lead is merged, and of two rivals that converge on each
        other the one with the higher score so far stays.
    score_frames / min_track_score: in TRACK the lead's line track score
        (`TrackResult.log_likelihood`: the log-likelihood ratio of "the matched lines are the
        target's" against "they are clutter") summed over its last score_frames frames with
        lines to match; below min_track_score the track is no better than clutter: lost (the
        score-drop deletion of MHT, Blackman & Popoli 1999 sec. 6.2); score_frames 0 = off.
    filter_sigma_px: the end-point noise (1-sigma, px) of the lines in the filter update (None:
        the association's TrackParams.sigma_px with the persistent offset below added).
    line_offset_sigma_px / line_offset_tau_s: the part of a detected line's end-point error that
        persists from frame to frame (a solar-cell gap detected 1.7-2.7 px inside the panel's
        rim for 30 frames, a whip's lit side), as a first-order Gauss-Markov offset of this
        1-sigma and correlation time per line. The filter takes each frame's lines as
        independent, so the update gets its white-equivalent level
        `line_offset_white_px(interval_s)` in quadrature with TrackParams.sigma_px: N frames
        then give no more information than the mean of N correlated offsets has; one frame's
        innovations (the time-averaged NIS test) are weighed at `frame_line_sigma_px`,
        hypot(TrackParams.sigma_px, line_offset_sigma_px). Default 0.35 px, as measured at the
        true pose (1.86 px in the update at 1 Hz); 0 = off (the lines white at
        TrackParams.sigma_px, the default before issue 13's last stop). On fresh black-sky seeds
        1101-1110 (500 s) the samples beyond 3 sigma fell from 4.0 % (off) to 0.4 %
        (docs/images_loop.md).
    filter_exclude_tags: model edge tags whose matched lines are left out of the filter update
        (still associated, scored and seen by the hypothesis test). ("antenna",) removes a
        systematic 1 px offset, and the black-sky campaign is more honest with it; it is off
        because with the target partly out of the frame the antennae fix the range
        (docs/images_loop.md, "End-point sigma").
    correlated_fixes / correlated_fixes_probability: an initiation whose residual chi-square
        is below this lower-tail quantile of its dof has its kinematic covariance scaled by the
        number of fixes (`ImageNavigator._batch`): the loop's initiations end at chi-square
        0.3-2 of 30. Off: it fixed the one silent run of the Earth campaign (seed 208) but on
        the black sky one run of the first five tracked a rival 32 samples wrong and the
        hypothesis sets took longer (docs/images_loop.md, "Over-confidence after an
        initiation").
    rival_asymmetry: a symmetric rival's initiated state also carries the model's asymmetry
        (`hypotheses.asymmetry_cov`, `vision.groups.symmetry_residual`: 2.4 cm and 3.5 deg for
        Tango's z flip, the line of sight by the fit's scale error, |t| x 3.5 deg) as one pose
        offset common to all its mapped fixes (`mekf.add_pose_offset_covariance`): the batch
        cannot average it down. (Added to each fix instead, the former option, it was averaged
        down and changed one run of ten for the worse.)
    rival_asymmetry_rate: with rival_asymmetry, the same covariance over the square of the
        fixes' span added to the rival's velocity and rate (`mekf.add_pose_rate_covariance`):
        the asymmetry error of the mapped fixes changes as the view turns, and a batch fits
        that drift as a rate (roe3 seed 2805 with the Earth behind: the right-attitude rival
        started 0.63 m off in range with the flip's range rate, ~0.1 m/s off, won its set and
        drifted 1.1 m in 5 s under a 5 cm sigma before the NIS test ended it).
    fading_probability: the filter's fading-memory test (FilterConfig.fading_probability) in
        the image loop (None: the scenario's filter setting, off by default). Measured with
        0.999 on fresh seeds 201-210 (docs/images_loop.md, "Fading memory"): black sky 9.6 %
        of the tracking samples beyond 3 sigma against 7.6 %, a flip tracked 37 s instead of
        10 s; with the Earth behind the target no change. Kept as an option.
    inertia_walk_min: the image loop raises the filter's inertia random walk
        (FilterConfig.inertia_walk, 1/sqrt(s)) to at least this. The loop's lines (8-10 per
        frame at ~1 px) carry ~60x the information of the paper's 4 lines at 5 px, and at that
        rate the EKF's inertia estimate goes over-confident through the flips of an
        intermediate-axis spin: simulated lines at 10 lines / 1 px, 12 seeds, the ratios' NEES
        median 15.9 (2 expected) with the scenario's 3e-4, 1.95 with 3e-3; with images
        (intermediate_axis 3401) 157 tracking samples of 1127 beyond 3 sigma against 16 of 1189
        (docs/navigation.md, "Inertia"). 0: the scenario's setting.
    """

    tracker: TrackerParams = TrackerParams()
    manager: ManagerParams = ManagerParams()
    monitor: MonitorConfig = MonitorConfig(nis_window=5, nis_alpha=1e-3)
    nis_innovations: str = "tracker"
    line_bias_sigma: float = 0.0
    line_bias_tau_s: float = 10.0
    frames: FrameChecks = FrameChecks(half_fov_deg=None)
    detect_roi_pad_px: float = 30.0
    detect_roi_max_area: float = 1.0
    max_sigma_pos_m: float = 0.3
    max_sigma_att_deg: float = 15.0
    reacquire_sigma_pos_m: float = 0.1
    reacquire_sigma_att_deg: float = 10.0
    init_every: int = 3
    init_with_sun: bool = True
    initiate_fixes: int = 5
    fix_sigma_pos_m: float = 0.02
    fix_sigma_att_deg: float = 3.0
    fix_max_rms_px: float = 3.0
    fix_floor_sigma_pos_m: float = 0.01
    fix_floor_sigma_att_deg: float = 1.0
    fix_jackknife: bool = False
    update_rival_offset_px: float = 0.0
    llr_threshold: float = math.log(100.0)
    min_hypothesis_frames: int = 5
    max_hypothesis_frames: int = 60
    hypothesis_gap_s: float = 10.0
    edge_margin: float = 0.2
    edge_veto: float = 0.1
    edge_min_px: float = 200.0
    agree_deg: float = 8.0
    agree_m: float = 0.1
    clutter_factor: float = 50.0
    clutter_release_factor: float = 30.0
    clutter_jump_factor: float = 4.0
    clutter_baseline_frames: int = 20
    clutter_hold_jump: float = 0.0
    nis_jump_factor: float = 5.0
    nis_jump_floor: float = 0.5
    nis_jump_frames: int = 3
    fix_prior_weight: float = 0.04
    symmetric_rivals: bool = True
    filter_sigma_px: float | None = None
    line_offset_sigma_px: float = 0.35
    line_offset_tau_s: float = 10.0
    filter_exclude_tags: tuple = ()
    score_frames: int = 5
    min_track_score: float = 0.0
    correlated_fixes: bool = False
    correlated_fixes_probability: float = 0.001
    rival_asymmetry: bool = True
    rival_asymmetry_rate: bool = True
    fading_probability: float | None = None
    inertia_walk_min: float = 3e-3

    def __post_init__(self):
        if int(self.init_every) < 1 or int(self.min_hypothesis_frames) < 1:
            raise InputError("ImageLoopParams.init_every and min_hypothesis_frames must be >= 1")
        if int(self.max_hypothesis_frames) < int(self.min_hypothesis_frames):
            raise InputError("ImageLoopParams.max_hypothesis_frames must be >= the minimum")
        if not (self.line_bias_sigma >= 0 and self.line_bias_tau_s > 0):
            raise InputError("ImageLoopParams.line_bias_sigma must be >= 0, line_bias_tau_s > 0")
        if not (self.line_offset_sigma_px >= 0 and self.line_offset_tau_s > 0):
            raise InputError(
                "ImageLoopParams.line_offset_sigma_px must be >= 0 and line_offset_tau_s > 0"
            )
        if self.nis_innovations not in ("filter", "tracker"):
            raise InputError('ImageLoopParams.nis_innovations must be "filter" or "tracker"')
        if int(self.initiate_fixes) < 2:
            raise InputError("ImageLoopParams.initiate_fixes must be >= 2")
        if not 0 < self.correlated_fixes_probability < 1:
            raise InputError("ImageLoopParams.correlated_fixes_probability must be in (0, 1)")
        if self.fading_probability is not None and not 0 <= self.fading_probability < 1:
            raise InputError("ImageLoopParams.fading_probability must be in [0, 1) or None")
        if not self.update_rival_offset_px >= 0:
            raise InputError("ImageLoopParams.update_rival_offset_px must be >= 0")
        if not self.inertia_walk_min >= 0:
            raise InputError("ImageLoopParams.inertia_walk_min must be >= 0")
        if not (self.nis_jump_factor >= 0 and self.nis_jump_floor >= 0):
            raise InputError("ImageLoopParams.nis_jump_factor and nis_jump_floor must be >= 0")
        if int(self.nis_jump_frames) < 1:
            raise InputError("ImageLoopParams.nis_jump_frames must be >= 1")
        if not self.clutter_hold_jump >= 0:
            raise InputError("ImageLoopParams.clutter_hold_jump must be >= 0")
        if not (self.clutter_jump_factor >= 0 and int(self.clutter_baseline_frames) >= 5):
            raise InputError(
                "ImageLoopParams.clutter_jump_factor must be >= 0 and clutter_baseline_frames >= 5"
            )
        if not (self.detect_roi_pad_px >= 0 and 0 < self.detect_roi_max_area <= 1):
            raise InputError(
                "ImageLoopParams.detect_roi_pad_px must be >= 0 and detect_roi_max_area in (0, 1]"
            )
        if not (self.clutter_factor >= 0 and self.clutter_release_factor >= 0):
            raise InputError(
                "ImageLoopParams.clutter_factor and clutter_release_factor must be >= 0"
            )

    def checks(self, camera: Camera) -> FrameChecks:
        """The frame checks with the camera's half field of view (unless given)."""
        if self.frames.half_fov_deg is not None:
            return self.frames
        return replace(self.frames, half_fov_deg=half_fov_diagonal_deg(camera))

    def filter_config(self, config: FilterConfig, interval_s: float) -> FilterConfig:
        """The scenario's filter configuration as the image loop runs it: the lines' range-scale
        error at its white-equivalent level (`line_scale_sigma`), the fading-memory test if
        set, and the inertia walk raised to `inertia_walk_min`."""
        scale_sigma = self.line_scale_sigma(interval_s)
        if scale_sigma > 0:
            config = replace(config, line_scale_sigma=scale_sigma)
        if self.fading_probability is not None:
            config = replace(config, fading_probability=float(self.fading_probability))
        if self.inertia_walk_min > config.inertia_walk:
            config = replace(config, inertia_walk=float(self.inertia_walk_min))
        return config

    def line_scale_sigma(self, interval_s: float) -> float:
        """The white-equivalent 1-sigma of the lines' range-scale error for updates every
        interval_s: sigma sqrt((1 + phi) / (1 - phi)), phi = exp(-interval_s / tau). The mean
        of N >> tau / interval_s samples of a first-order Gauss-Markov sequence has the
        variance sigma^2 (1 + phi) / ((1 - phi) N): N independent errors of this sigma average
        to the same, so what the filter infers from many frames (the range rate) is not
        over-confident."""
        return gauss_markov_white(self.line_bias_sigma, self.line_bias_tau_s, interval_s)

    def line_offset_white_px(self, interval_s: float) -> float:
        """The white-equivalent 1-sigma (px) of the lines' persistent offset for updates every
        interval_s: sigma sqrt((1 + phi) / (1 - phi)), phi = exp(-interval_s / tau) (the variance
        of the mean of N >> tau / interval_s samples of the offset, times N; as
        line_scale_sigma)."""
        return gauss_markov_white(self.line_offset_sigma_px, self.line_offset_tau_s, interval_s)

    def frame_line_sigma_px(self, sigma_px: float) -> float:
        """The end-point noise (px) of one frame's lines, hypot(sigma_px, line_offset_sigma_px):
        the variance of a single innovation (white noise and the persistent offset), which the
        time-averaged NIS test weighs; the white-equivalent level of `filter_line_sigma_px`
        holds for what many frames add up to, not for one frame."""
        return math.hypot(float(sigma_px), float(self.line_offset_sigma_px))

    def filter_line_sigma_px(self, sigma_px: float, interval_s: float) -> float:
        """The end-point noise (px) of the lines in the filter update: filter_sigma_px if set,
        else hypot(sigma_px, line_offset_white_px(interval_s))."""
        if self.filter_sigma_px is not None:
            return float(self.filter_sigma_px)
        return math.hypot(float(sigma_px), self.line_offset_white_px(interval_s))


def gauss_markov_white(sigma: float, tau_s: float, interval_s: float) -> float:
    """The white-equivalent 1-sigma of a first-order Gauss-Markov error (1-sigma `sigma`,
    correlation time tau_s) sampled every interval_s: sigma sqrt((1 + phi) / (1 - phi)),
    phi = exp(-interval_s / tau_s); 0 for sigma <= 0."""
    if sigma <= 0:
        return 0.0
    phi = math.exp(-float(interval_s) / float(tau_s))
    return float(sigma) * math.sqrt((1.0 + phi) / (1.0 - phi))


class NullObserver:
    """Discards the rows, events and images of the navigator."""

    def row(self, **kw) -> dict:
        return kw

    def event(self, kind: str, k: int, t: float, **kw) -> None:
        return None

    def image(self, k: int, image, segments) -> None:
        return None


def with_loop_overrides(params: ImageLoopParams, overrides: dict | None) -> ImageLoopParams:
    """`params` with dotted-key overrides, e.g. {"clutter_factor": 0, "tracker.track.sigma_px":
    1.5, "manager.lost_after": 20} (the CLI's `--loop-set KEY=VALUE`). Lists become tuples; the
    dataclasses check their own values. An unknown key is an InputError naming the valid ones."""
    out = params
    for key, value in (overrides or {}).items():
        out = _set(out, str(key).split("."), value, str(key))
    return out


def _set(obj, path: list[str], value, key: str):
    names = [f.name for f in fields(obj)]
    head = path[0]
    if head not in names:
        raise InputError(
            f"unknown image-loop option {key!r}: {type(obj).__name__} has {', '.join(names)}"
        )
    cur = getattr(obj, head)
    if len(path) > 1:
        if not is_dataclass(cur):
            raise InputError(f"image-loop option {key!r}: {head} has no fields")
        return replace(obj, **{head: _set(cur, path[1:], value, key)})
    if is_dataclass(cur):
        raise InputError(f"image-loop option {key!r} is a group: set one of its fields")
    if isinstance(value, list):
        value = tuple(value)
    try:
        return replace(obj, **{head: value})
    except (TypeError, ValueError) as exc:
        raise InputError(f"image-loop option {key!r} = {value!r}: {exc}") from None
