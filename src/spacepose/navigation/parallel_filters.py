"""The parallel filters of the image loop: methods of `navigation.image_nav.ImageNavigator`.

After an initiation the chains that initiated (the answer of pose initialization, its
alternatives and the model's symmetric rivals) run as parallel filters (`HypothesisSet`):
each is propagated and updated with its own `track` result, their track scores (log-likelihoods)
and the edge evidence (`vision.tracker.discriminate`) are summed against the lead, and the set
is resolved when both tests agree (`hypotheses.agreed_winner`) or declared ambiguous after
`ImageLoopParams.max_hypothesis_frames`. The class only holds methods; the state (`bank`,
`counts`, the parameters, the observer) is the navigator's.
"""

from __future__ import annotations

from ..errors import InputError
from ..vision.tracker import discriminate, pose_distance, track
from .hypotheses import (
    Chain,
    HypothesisSet,
    agreed_winner,
    asymmetry_cov,
    resolution_info,
    symmetric_fix,
)
from .mekf import (
    ServicerGeometry,
    UpdateStats,
    add_pose_offset_covariance,
    add_pose_rate_covariance,
    carry_inertia,
    pose_covariance_camera,
    predict,
    predicted_pose,
    update_lines,
)

__all__ = ["ParallelFilters"]


class ParallelFilters:
    """The parallel-filter methods of ImageNavigator (its attributes: `bank`, `chains`, `p`,
    `mp`, `tp`, `tp_update`, `config`, `camera`, `model`, `counts`, `obs`, `resolutions`,
    `symmetries`, `symmetry_centre`; its methods `_measurements`, `_same`, `_batch`)."""

    def _advance(self, c: Chain, t: float, geom: ServicerGeometry):
        if c.state.t < t - 1e-9:
            c.state = predict(c.state, c.geom or geom, t - c.state.t, self.config)
        c.geom = geom

    def _coast_rivals(self, t, geom):
        if self.bank is not None:
            for c in self.bank.chains[1:]:
                self._advance(c, t, geom)

    def _hypothesis_test(self, k, t, geom, det, lead_res, frame):
        """Update the rivals with their own track results, add the log-likelihoods and the
        edge evidence against the lead, and resolve the set when the two tests agree
        (ImageLoopParams: llr_threshold, edge_margin). Returns (the state of a rival that
        won or None, ambiguous: unresolved after max_hypothesis_frames)."""
        b = self.bank
        if b is None:
            return None, False
        gap = self.p.hypothesis_gap_s
        if gap > 0 and b.last_t is not None and t - b.last_t > gap:
            b.recent = 0  # after a coast the resolution needs min_hypothesis_frames again
        b.last_t = t
        b.frames += 1
        b.recent += 1
        lead = b.chains[0]
        lead.ll += lead_res.log_likelihood
        lead_pose = (lead_res.q_c_t, lead_res.t_c)
        tracked = []
        for c in b.chains[1:]:
            self._advance(c, t, geom)
            q, tc = predicted_pose(c.state, geom)
            P = pose_covariance_camera(c.state, geom)
            res = track(det, q, tc, P, self.camera, self.model, self.tp_update)
            if self._agree((res.q_c_t, res.t_c), lead_pose):
                # converged onto the lead: the same hypothesis (merged, not a rival)
                c.few = self.mp.lost_after
                self.counts["merged"] += 1
                continue
            twin = next((o for o in tracked if self._agree(o[1], (res.q_c_t, res.t_c))), None)
            if twin is not None:
                # two rivals on one pose (a symmetric rival beside an alternative that holds
                # the same flip): the one with the higher score so far stays
                self.counts["merged"] += 1
                if c.ll + res.log_likelihood <= twin[0].ll:  # (the twin's has this frame's)
                    c.few = self.mp.lost_after
                    continue
                twin[0].few = self.mp.lost_after
                tracked.remove(twin)
            tracked.append((c, (res.q_c_t, res.t_c)))
            c.ll += res.log_likelihood
            c.few = c.few + 1 if len(res.association) < self.mp.min_lines else 0
            d = discriminate(frame.image, self.camera, self.model, (res.q_c_t, res.t_c),
                             lead_pose, sun_c=frame.sun_c)  # fmt: skip
            c.edge_net += d.net_a - d.net_b
            c.edge_w += d.weight
            if len(res.association) >= self.mp.min_lines:
                try:
                    meas = self._measurements(res, det)
                    c.state, _ = update_lines(c.state, geom, meas, self.config, UpdateStats())
                except InputError:
                    c.few = self.mp.lost_after
        b.chains = [lead] + [c for c in b.chains[1:] if c.few < self.mp.lost_after]
        if b.recent < self.p.min_hypothesis_frames and len(b.chains) > 1:
            return None, False
        win, by = self._agreed_winner(b.chains)
        if win is None:
            if b.frames < self.p.max_hypothesis_frames:
                return None, False
            self._resolved(k, t, b, None, "ambiguous")
            return None, True
        self._resolved(k, t, b, win, by)
        if win is lead:
            return None, False
        self.counts["switches"] += 1
        return win.state, False

    def _agree(self, a, b) -> bool:
        """Whether poses a and b, (q_c_t, t_c), are one hypothesis (agree_deg, agree_m)."""
        ang, dist = pose_distance(*a, *b)
        return ang < self.p.agree_deg and dist < self.p.agree_m

    def _agreed_winner(self, chains) -> tuple:
        p = self.p
        return agreed_winner(chains, p.llr_threshold, p.edge_margin, p.edge_veto, p.edge_min_px)

    def _resolved(self, k, t, b: HypothesisSet, win, by: str) -> None:
        info = resolution_info(b, win, by, t, self.p.edge_min_px)
        if win is not None:
            self.counts["hypotheses_resolved"] += 1
            self.counts["flips_resolved"] += int(b.had_flip)
        else:
            self.counts["ambiguous_sets"] += 1
        self.resolutions.append({"t_s": t, "k": k, **info})
        self.obs.event("hypotheses_resolved" if win is not None else "ambiguous", k, t, **info)
        self.bank = None

    def _symmetric_rivals(self, c: Chain, chains: list, state) -> list:
        """The initiated chain's fixes under each proper symmetry of the model, initiated (a
        body and its near-symmetric 180 deg flip explain the shared lines about equally well
        and follow the same dynamics: pose initialization does not always offer the flip, so
        the parallel filters always weigh it). Also when another chain holds that pose: it may
        be a poor initiation of it (tumble_c seed 3702: 11 deg off, the mapped fixes 1 deg);
        twins are merged in `_hypothesis_test`. With `rival_asymmetry` the model's asymmetry
        is added once to the initiated state, as an offset common to all the mapped fixes, and with
        `rival_asymmetry_rate` as a rate of that offset over the fixes' span."""
        if not self.p.symmetric_rivals:
            return []
        out = []
        for A, asym in self.symmetries:
            fixes = [symmetric_fix(f, A, self.symmetry_centre) for f in c.fixes]
            if any(self._same(fixes[-1], o.fixes[-1]) for o in [c, *out]):
                continue
            batch = fixes[-self.p.initiate_fixes :]
            r = self._batch(batch, None)
            if r.ok:
                s = r.state
                if asym is not None:  # one fit's asymmetry error, common to all its fixes
                    last = batch[-1]
                    Q = asymmetry_cov(*asym, last.t_c)
                    s = add_pose_offset_covariance(s, last.geom, Q)
                    span = last.t - batch[0].t
                    if self.p.rival_asymmetry_rate and span > 0:
                        # ... which may drift by as much over the fixes' span
                        s = add_pose_rate_covariance(s, last.geom, Q / span**2)
                rank = len(chains) + len(out)
                out.append(Chain(fixes, flip=True, rank=rank, state=carry_inertia(s, state)))
        self.counts["symmetric_rivals"] += len(out)
        return out

    def _start_bank(self, k, t, geom, quality):
        """The initiated chains become parallel filters, the run's (the best) first."""
        self.counts["initiations"] += 1
        ok = [c for c in self.chains if c.state is not None]
        lead_state = quality.initiation.state
        ok.sort(key=lambda c: (c.state is not lead_state, -c.ll))
        for c in ok:
            c.ll, c.geom = 0.0, geom
        self.obs.event(
            "initiated",
            k,
            t,
            chi2=float(quality.initiation.chi2),
            dof=int(quality.initiation.dof),
            hypotheses=len(ok),
            flips=sum(c.flip for c in ok),
        )
        self.chains = []
        if len(ok) > 1:
            self.counts["hypothesis_sets"] += 1
            self.bank = HypothesisSet(ok, t, 0, any(c.flip for c in ok) or ok[0].flip)
        else:
            self.bank = None
