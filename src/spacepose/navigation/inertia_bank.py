"""A bank of filters over the shapes an inertia prior can be wrong by (multiple-model estimation).

Why: the filter's a-priori inertia is the target model's homogeneous-solid tensor
(`models.mass.model_inertia`), and a real target's mass is not where its outline is. When the
truth is in another *shape basin* (a rod where the prior says a plate, or its major axis along
the prior's minor one) the EKF has to reorder the moments through a sphere, and is inconsistent
while it does: on the held-out random tumble rt5313 (a near-prolate body, the prior oblate) the
attitude was 83.5 % inside 3-sigma with three track losses over the first ~800 s. A filter whose
prior is in the right basin converges in ~100 s (measured: mean NIS 1.10 against 2.36 over the
first 400 s).

Hypotheses (`inertia_hypotheses`): the prior's second moments ``s = (s1, s2, s3)`` about its
principal axes (``J_p = (s2 + s3, s1 + s3, s1 + s2)``, `navigation.inertia`) permuted over the
axes, and their reciprocals ``1 / s`` permuted (the dual shape: a plate becomes a rod of the same
aspect and back); any positive ``s`` is a rigid body, so every hypothesis is one. Near-duplicates
(normalised tensors within `InertiaBankConfig.same_tol`, Frobenius) are dropped; hypothesis 0 is
the prior itself. Each has the prior's sigmas.

The bank (multiple-model adaptive estimation: Magill 1965; Maybeck 1982, vol. 2, ch. 10.8;
Bar-Shalom, Li & Kirubarajan 2001, 11.6.2): every member is propagated and updated with the same
lines; its log-likelihood accumulates `UpdateStats.log_likelihood` (the predictive density of
each epoch's lines, gated lines at their gate); the posterior weight of member i is
``prior_i exp(LL_i)`` normalised, with the prior itself weighted `prior_weight` and the others
sharing the rest. The lead (largest posterior) is the run's estimate. A member whose posterior
falls below `prune_probability`, or whose filter fails, leaves the bank. The bank resolves to its
lead when the lead's posterior exceeds `resolve_probability` after at least `min_updates`
updates, or after `time_s`, or when the track is reset or lost (the lead is kept).

It starts once the tracking filter's Euler model (`FilterState.euler_active`) has run for
`start_after_s` without a break, and ends when it has been off for `idle_s`: while it is off,
every member predicts the same (the constant-rate fallback, the inertia held as consider states)
and nothing can tell them apart, so a principal-axis spin (roe1-3, whose excitation can flicker
over the threshold for a few steps of the initial transient) never pays for it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError, check_fields
from ..rotations import dcm_from_quat
from .inertia import InertiaPrior, moment_ratios, params_from_inertia, principal_moments
from .mekf import (
    FilterConfig,
    FilterState,
    ServicerGeometry,
    UpdateStats,
    predict,
    update_lines,
)

__all__ = [
    "InertiaBank",
    "InertiaBankConfig",
    "InertiaBankRun",
    "InertiaHypothesis",
    "bank_predict",
    "bank_update",
    "inertia_hypotheses",
    "resolve_bank",
    "start_bank",
]


@dataclass(frozen=True)
class InertiaBankConfig:
    """time_s: the longest a bank runs after it starts (s); start_after_s: it starts once the
    Euler model has run that long without a break (a transient flicker of the excitation on a
    principal-axis spin starts none); idle_s: it ends (the lead kept) when the Euler model has
    been off that long (the members then predict alike); prior_weight: the prior's own
    hypothesis' a-priori probability (the others share the rest equally); resolve_probability:
    the lead's posterior that resolves the bank, after min_updates line updates;
    prune_probability: members below it leave; same_tol: hypotheses whose trace-normalised
    tensors differ by less (Frobenius norm) are one."""

    time_s: float = 600.0
    start_after_s: float = 10.0
    idle_s: float = 60.0
    prior_weight: float = 0.5
    resolve_probability: float = 0.999
    prune_probability: float = 1e-4
    min_updates: int = 30
    same_tol: float = 0.05

    def __post_init__(self):
        check_fields(self, ("time_s", "idle_s", "same_tol"), "inertia_bank", positive=True)
        check_fields(self, ("start_after_s",), "inertia_bank", positive=False)
        for name in ("prior_weight", "resolve_probability", "prune_probability"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 < v < 1.0):
                raise InputError(f"inertia_bank.{name} must be in (0, 1), got {v!r}")
        if self.prune_probability >= self.resolve_probability:
            raise InputError("inertia_bank.prune_probability must be below resolve_probability")
        if not (isinstance(self.min_updates, int) and self.min_updates >= 1):
            raise InputError(
                f"inertia_bank.min_updates must be an int >= 1, got {self.min_updates!r}"
            )


@dataclass(frozen=True)
class InertiaHypothesis:
    """One shape: its label, the prior's tensor it stands for (target axes, the prior's trace),
    and the prior (with the original's sigmas) a member starts from."""

    label: str
    tensor: np.ndarray
    prior: InertiaPrior

    def ratios(self) -> list:
        """Principal moments over the largest, sorted (a compact description of the shape)."""
        w = np.linalg.eigvalsh(self.tensor)
        return (w / w.max()).tolist()


def _axes_label(perm) -> str:
    return "".join("xyz"[i] for i in perm)


def inertia_hypotheses(prior: InertiaPrior, same_tol: float = 0.05) -> list[InertiaHypothesis]:
    """The prior (first), its second moments permuted over its principal axes, and the dual
    shape's (reciprocal second moments) permuted; near-duplicates dropped (module docstring)."""
    l, q = params_from_inertia(prior.inertia)
    V = dcm_from_quat(q)  # principal -> target axes, columns sorted by increasing moment
    s = np.r_[np.exp(l), 1.0]  # second moments about those axes, s3 = 1
    J_prior = np.asarray(prior.inertia, float)
    trace = float(np.trace(J_prior) if J_prior.ndim == 2 else J_prior.sum())
    out: list[InertiaHypothesis] = []

    def add(label: str, s_axes: np.ndarray) -> None:
        J = (V * principal_moments(np.log(s_axes[:2] / s_axes[2]))) @ V.T
        Jn = J / np.trace(J)
        if any(np.linalg.norm(Jn - h.tensor / np.trace(h.tensor)) < same_tol for h in out):
            return
        J = J * trace / np.trace(J)  # the prior's scale (the filter only sees the shape)
        p = replace(prior, inertia=tuple(map(tuple, J)), source=f"{prior.source}; {label}")
        out.append(InertiaHypothesis(label, J, p))

    add("prior", s)
    for kind, base in (("permuted", s), ("dual", 1.0 / s)):
        for perm in itertools.permutations(range(3)):
            if kind == "permuted" and perm == (0, 1, 2):
                continue
            add(f"{kind} {_axes_label(perm)}", base[list(perm)])
    return out


@dataclass(frozen=True)
class InertiaBank:
    """Members (FilterState), their hypotheses' labels, log prior weights + log-likelihoods,
    the start time, the number of line updates, and what happened (t, kind, detail)."""

    members: tuple
    labels: tuple
    log_weight: np.ndarray
    t_start: float
    updates: int = 0
    events: tuple = ()
    dropped: dict = field(default_factory=dict)  # label -> (t, why)

    def posterior(self) -> np.ndarray:
        w = self.log_weight - self.log_weight.max()
        p = np.exp(w)
        return p / p.sum()

    @property
    def lead(self) -> int:
        return int(np.argmax(self.log_weight))

    @property
    def state(self) -> FilterState:
        """The lead member's state: the run's estimate while the bank runs."""
        return self.members[self.lead]


def _member(state: FilterState, h: InertiaHypothesis) -> FilterState:
    """`state` with its inertia states and their covariance block from `h`'s prior (cross terms
    with the other states zeroed: the hypothesis says nothing about them)."""
    l, q, P_in = h.prior.mean_and_covariance()
    sl = state.inertia_slice
    P = state.P.copy()
    P[sl, :] = 0.0
    P[:, sl] = 0.0
    P[sl, sl] = P_in
    adapt = state.adapt
    if adapt is not None:
        dP = adapt.dP.copy()
        dP[:, sl, :] = 0.0
        dP[:, :, sl] = 0.0
        adapt = replace(adapt, dP=dP)
    return replace(state, inertia_l=l, q_t_p=q, P=P, adapt=adapt)


def start_bank(
    state: FilterState, prior: InertiaPrior, config: InertiaBankConfig
) -> InertiaBank | None:
    """A bank from the running filter's state: member 0 keeps `state` as it is (what it has
    learnt), the others start from their hypotheses' priors. None when the prior has a single
    shape (a sphere) or the state has no inertia states."""
    if state.inertia_l is None:
        return None
    hyps = inertia_hypotheses(prior, config.same_tol)
    if len(hyps) < 2:
        return None
    members = (state,) + tuple(_member(state, h) for h in hyps[1:])
    rest = (1.0 - config.prior_weight) / (len(hyps) - 1)
    logw = np.log(np.r_[config.prior_weight, np.full(len(hyps) - 1, rest)])
    detail = ", ".join(f"{h.label} ({'/'.join(f'{r:.2f}' for r in h.ratios())})" for h in hyps)
    return InertiaBank(
        members,
        tuple(h.label for h in hyps),
        logw,
        float(state.t),
        events=((float(state.t), "started", f"{len(hyps)} shapes: {detail}"),),
    )


def _drop(bank: InertiaBank, why: dict, t: float) -> InertiaBank:
    """The bank without the members `why` names ({member index: the reason it leaves}), each
    recorded with `t` and its reason."""
    dropped = dict(bank.dropped)
    for i, reason in why.items():
        dropped[bank.labels[i]] = (float(t), reason)
    idx = [i for i in range(len(bank.members)) if i not in why]
    return replace(
        bank,
        members=tuple(bank.members[i] for i in idx),
        labels=tuple(bank.labels[i] for i in idx),
        log_weight=bank.log_weight[idx],
        dropped=dropped,
    )


def bank_predict(
    bank: InertiaBank, geom: ServicerGeometry, dt: float, config: FilterConfig
) -> InertiaBank:
    """Every member propagated by `dt`; a member whose prediction fails leaves the bank (the
    lead's failure is raised: it is the run's filter)."""
    out, why = [], {}
    for i, m in enumerate(bank.members):
        try:
            out.append(predict(m, geom, dt, config))
        except InputError:
            if i == bank.lead:
                raise
            out.append(m)
            why[i] = "prediction failed"
    bank = replace(bank, members=tuple(out))
    return _drop(bank, why, bank.members[0].t) if why else bank


def bank_update(
    bank: InertiaBank,
    geom: ServicerGeometry,
    meas,
    config: FilterConfig,
    bank_config: InertiaBankConfig,
) -> tuple[InertiaBank, UpdateStats]:
    """Every member updated with the same lines, its log weight increased by the lines'
    log-likelihood; members below the prune probability leave, and so do members whose update
    failed (never the lead: the lead's failure is raised). Returns (bank, the new lead's
    UpdateStats)."""
    n = len(bank.members)
    out, stats, failed = [], [], np.zeros(n, bool)
    logw = bank.log_weight.copy()
    for i, m in enumerate(bank.members):
        try:
            new, st = update_lines(m, geom, meas, config, UpdateStats())
        except InputError:
            if i == bank.lead:
                raise
            new, st, failed[i] = m, UpdateStats(), True
        out.append(new)
        stats.append(st)
        logw[i] += st.log_likelihood
    logw[failed] = -np.inf  # a member left behind is no candidate for the lead
    bank = replace(bank, members=tuple(out), log_weight=logw, updates=bank.updates + 1)
    t = out[0].t
    pruned = ~failed & (bank.posterior() < bank_config.prune_probability)
    pruned[bank.lead] = False
    lead_stats = stats[bank.lead]
    why = {int(i): "update failed" for i in np.nonzero(failed)[0]}
    why.update({int(i): "posterior below the prune probability" for i in np.nonzero(pruned)[0]})
    if why:
        bank = _drop(bank, why, t)
    return bank, lead_stats


def resolve_bank(
    bank: InertiaBank, t: float, config: InertiaBankConfig, why: str | None = None
) -> tuple[FilterState, dict] | None:
    """(the lead's state, the bank's record) when the bank resolves at `t` (its lead's
    posterior reached `resolve_probability` after `min_updates` updates, its time is up, or
    `why` says it must end: a track reset or loss), else None."""
    p = bank.posterior()
    if why is None:
        if len(bank.members) == 1 or (
            bank.updates >= config.min_updates and p.max() >= config.resolve_probability
        ):
            why = "resolved"
        elif t - bank.t_start >= config.time_s:
            why = "time limit"
        else:
            return None
    lead = bank.lead
    st = bank.members[lead]
    r, _ = moment_ratios(st.inertia_l)
    record = {
        "started_s": bank.t_start,
        "ended_s": float(t),
        "how": why,
        "chosen": bank.labels[lead],
        "chosen_is_prior": bank.labels[lead] == "prior",
        "posterior": {lab: float(v) for lab, v in zip(bank.labels, p, strict=True)},
        "log_likelihood_margin": (
            float(np.sort(bank.log_weight)[-1] - np.sort(bank.log_weight)[-2])
            if len(bank.members) > 1
            else None
        ),
        "updates": bank.updates,
        "dropped": {k: {"t_s": v[0], "why": v[1]} for k, v in bank.dropped.items()},
        "ratios_at_end": r.tolist(),
        "events": [list(e) for e in bank.events],
    }
    return st, record


class InertiaBankRun:
    """A run's inertia bank, used like a filter by the run's loop (`analysis.run`): `predict`
    and `update` act on the bank's members while it runs (the plain filter otherwise), `step`
    after each step starts it (once per run, when the tracking filter's Euler model has run for
    `start_after_s`) or resolves it, `end` ends it when the track is reset or lost (the lead kept),
    `finish` gives its record. `config` None: no bank."""

    def __init__(self, config: InertiaBankConfig | None, prior: InertiaPrior | None):
        self.config = config
        self.prior = prior
        self.bank = None
        self.tried = False
        self.record: dict | None = None
        self.active_since: float | None = None  # the Euler model on since (tracking)
        self.idle_since: float | None = None  # off since, while the bank runs

    def predict(self, state: FilterState, geom, dt: float, cfg: FilterConfig) -> FilterState:
        if self.bank is None:
            return predict(state, geom, dt, cfg)
        self.bank = bank_predict(self.bank, geom, dt, cfg)
        return self.bank.state

    def update(self, state: FilterState, geom, meas, cfg: FilterConfig):
        if self.bank is None:
            return update_lines(state, geom, meas, cfg, UpdateStats())
        self.bank, stats = bank_update(self.bank, geom, meas, cfg, self.config)
        return self.bank.state, stats

    def step(self, state: FilterState | None, t: float, tracking: bool) -> FilterState | None:
        """After a step: start the bank (once the tracking filter's Euler model has run for
        `start_after_s` without a break), or resolve it (or end it when not tracking, or when
        the Euler model has been off for `idle_s`: nothing to tell the members apart)."""
        if self.config is None or state is None:
            return state
        active = bool(state.euler_active and tracking)
        if not active:
            self.active_since = None
        elif self.active_since is None:
            self.active_since = t
        if self.bank is None:
            if (
                not self.tried
                and active
                and self.prior is not None
                and t - self.active_since >= self.config.start_after_s
            ):
                self.tried = True
                self.bank = start_bank(state, self.prior, self.config)
            return state
        self.idle_since = None if active else (self.idle_since if self.idle_since else t)
        why = None if tracking else "track not tracking"
        if (
            why is None
            and self.idle_since is not None
            and t - self.idle_since >= self.config.idle_s
        ):
            why = "not excited (the Euler model off)"
        res = resolve_bank(self.bank, t, self.config, why)
        if res is None:
            return self.bank.state
        state, self.record = res
        self.bank = None
        return state

    def end(self, state: FilterState | None, t: float, why: str) -> FilterState | None:
        """End a running bank now (its lead kept; the caller replaces the state)."""
        if self.bank is None:
            return state
        state, self.record = resolve_bank(self.bank, t, self.config, why)
        self.bank = None
        return state

    def finish(self, state, t: float) -> dict | None:
        """The record at the end of the run (a bank still running ends here)."""
        self.end(state, t, "end of run")
        return self.record
