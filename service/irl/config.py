"""Typed, validated hyperparameters for every algorithm (pydantic, extra="forbid").

An unknown key or an out-of-range value raises ``pydantic.ValidationError`` (a ValueError), so
the jobs API can answer 422 straight from it. Each field's description is its documentation.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = Field(default=0, ge=0, description="Seed of every random draw of the algorithm.")
    max_accel: float = Field(
        default=3.0, gt=0, le=10, description="Vehicle acceleration limit [m/s^2]."
    )
    max_decel: float = Field(
        default=9.0, gt=0, le=15, description="Vehicle braking limit [m/s^2] (>0)."
    )


class _Group(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GBIRLInner(_Group):
    """The inner loop: ADHDP value iteration on a polynomial Q (thesis Eq. 16-18)."""

    n_patterns: int = Field(
        default=2000,
        ge=50,
        le=100_000,
        description="Random (x, u) patterns around the driver's states; the Q-function is "
        "fitted on them.",
    )
    inner_iterations: int = Field(
        default=200,
        ge=1,
        le=5000,
        description="Cap on value iterations per inner solve (a warm-started solve stops at 60).",
    )
    inner_tol: float = Field(
        default=1e-5, gt=0, description="Stop when ||W_{j+1}-W_j|| < inner_tol * ||W|| (relative)."
    )
    gamma: float | None = Field(
        default=None,
        gt=0,
        lt=1,
        description="Discount per step of the inner dynamics (None: 0.8 with an IDM intent, "
        "else 0.95; docs/irl.md says why).",
    )
    ridge: float = Field(
        default=1e-7, ge=0, description="Ridge on the least-squares weight update."
    )
    dynamics: Literal["kinematics", "learned"] = Field(
        default="kinematics",
        description="Next-state model: exact kinematics, or an MLP fitted on the recorded "
        "transitions.",
    )
    state_degree: int = Field(
        default=2, ge=1, le=4, description="Max degree of state-only monomials."
    )
    u_linear_degree: int = Field(
        default=1,
        ge=0,
        le=3,
        description="Max degree of state monomials multiplying u (the policy's degree).",
    )
    u_quadratic_degree: int = Field(
        default=0, ge=0, le=2, description="Max degree of state monomials multiplying u^2."
    )


IDM_PARAMETERS = ("v0", "T", "s0", "a", "b")


INTENT_PRIOR_MAX_STRENGTH = 100.0


class IntentPrior(_Group):
    """A prior on the IDM intent besides the textbook one: typically a population model's
    prediction for this driver (``source`` names the model). The intent's calibration adds
    ``strength * sum(((ln p - ln centre) / scale)^2)`` to its spacing RMSPE, on top of the
    textbook prior (``combine="add"``) or instead of it (``"replace"``)."""

    centre: dict[str, float] = Field(
        description="IDM parameters at the prior's centre (v0, T, s0, a, b; SI units)."
    )
    scale: dict[str, float] = Field(
        description="Standard deviation of each parameter's logarithm (0.01 .. 5)."
    )
    # up to 100: a population's check may all but pin a driver with a few seconds of data to
    # the population's own IDM (service.irl.population.CHECK_STRENGTHS)
    strength: float = Field(
        ge=0, le=INTENT_PRIOR_MAX_STRENGTH, description="Weight of the prior in the calibration."
    )
    source: str = Field(
        default="",
        max_length=100,
        pattern=r"^[A-Za-z0-9_.:-]*$",
        description="Where the prior comes from, e.g. the population model's id.",
    )
    # "replace" is the default because that is what a config without the field meant.
    combine: Literal["replace", "add"] = Field(
        default="replace",
        description="'add': this prior's precision adds to the textbook prior at "
        "intent_prior_strength (strength 0 leaves the fit exactly as without it); "
        "'replace': this prior alone.",
    )

    @model_validator(mode="after")
    def _check(self) -> IntentPrior:
        for name, values, lo, hi in (
            ("centre", self.centre, 1e-3, 1e3),
            ("scale", self.scale, 0.01, 5.0),
        ):
            if set(values) != set(IDM_PARAMETERS):
                raise ValueError(f"{name} needs exactly the keys {', '.join(IDM_PARAMETERS)}")
            bad = [k for k, v in values.items() if not lo <= v <= hi]
            if bad:
                raise ValueError(f"{name}: {', '.join(bad)} outside {lo:g} .. {hi:g}")
        return self


class GBIRLReward(_Group):
    """The form of the learned reward."""

    intent: Literal["none", "idm"] = Field(
        default="idm",
        description=(
            "Intended acceleration in the reward's comfort term: 'none' penalises u^2, 'idm' "
            "penalises (u - a_IDM(x))^2 with IDM calibrated first on the same episodes, and "
            "adds a_IDM(x) as a basis coordinate."
        ),
    )
    intent_prior_strength: float = Field(
        default=0.3,
        ge=0,
        le=100,
        description="With intent='idm': the intent's IDM is a MAP estimate under a prior of this "
        "strength towards the textbook parameters (IDMConfig.prior_strength).",
    )
    intent_prior_form: Literal["additive", "relative"] = Field(
        default="additive",
        description="How that prior meets the intent's calibration error (IDMConfig.prior_form).",
    )
    intent_prior_per_s: float | None = Field(
        default=None,
        gt=0,
        le=3600,
        description="The seconds of data intent_prior_strength is the weight for; more data "
        "weigh it down in proportion (IDMConfig.prior_per_s; None: a fixed weight).",
    )
    intent_prior: IntentPrior | None = Field(
        default=None,
        description="With intent='idm': a further prior on the intent, e.g. from a population "
        "model, added to the textbook one or replacing it (IntentPrior.combine).",
    )
    intent_bags: int = Field(
        default=5,
        ge=0,
        le=10,
        description="With intent='idm' and 2 or more: the intent is the geometric mean of this "
        "many calibrations, each on the data without one contiguous 1/intent_bags of every "
        "episode (bagging against the variance of a fit on little data; chosen by grouped "
        "cross-validation, docs/irl.md); 0 or 1: one calibration on all of it.",
    )
    intent_bag_seconds: tuple[float, float] = Field(
        default=(25.0, 120.0),
        description="The intent is bagged only for demonstrations lasting this many seconds "
        "together (from, to): below, a left-out fifth is shorter than a held-out part may be "
        "(selection.min_holdout_s); above, the bags cost time (1.6-1.8 x a 5-minute fit's "
        "CPU) and, opened to every length, lost on the benchmark's 70/30 run (docs/irl.md).",
    )
    intent_family_switch_ratio: float = Field(
        default=0.2,
        ge=0,
        le=1,
        description="With intent='idm': the controller is SUMO's Krauss model, calibrated as "
        "the intent is, when its calibration error is below this fraction of the IDM "
        "intent's: a driver who drives as Krauss does, on overwhelming evidence (on a minute "
        "or more of a real drive the lowest ratio was 0.30, docs/irl.md); 0: never.",
    )
    intent_family_min_s: float = Field(
        default=60.0,
        ge=0,
        le=3600,
        description="Krauss is considered only for demonstrations lasting this many seconds "
        "together: on less, a six-parameter fit's low error is no evidence (on 10 s of a "
        "real drive it once fell to 0.16 of the intent's and drove the rest worse).",
    )

    @model_validator(mode="after")
    def _check_bag_seconds(self) -> GBIRLReward:
        lo, hi = self.intent_bag_seconds
        if not 0 <= lo <= hi <= 86400:
            raise ValueError("intent_bag_seconds must be (from, to) with 0 <= from <= to <= 86400")
        return self

    gap_form: Literal["linear", "ratio"] = Field(
        default="ratio", description="Gap error in the reward: s - s_des, or s_des (s_des/s - 1)."
    )
    free_speed_term: bool = Field(
        default=True,
        description="Learn a desired free speed v_free and its weight w_v in the reward.",
    )


class GBIRLOuter(_Group):
    """The outer loop: Adam on the reward parameters through the inner fixed point."""

    lr: float = Field(
        default=0.05, gt=0, le=10, description="Adam's learning rate (raw parameter units)."
    )
    outer_steps: int = Field(
        default=10, ge=0, le=10_000, description="Adam steps per refined restart."
    )
    restarts: int = Field(
        default=8, ge=1, le=1000, description="Initial reward parameters screened."
    )
    refine: int = Field(
        default=2, ge=1, le=100, description="Best screened restarts refined by Adam."
    )
    policy_weight: float = Field(
        default=0.05,
        ge=0,
        description="Weight of the normalised open-loop policy error next to the closed-loop "
        "spacing loss.",
    )
    window_s: float = Field(
        default=25.0,
        gt=0,
        description="Length [s] of the closed-loop loss's multiple-shooting windows (which "
        "start every half window).",
    )
    max_windows: int = Field(default=40, ge=1, description="Cap on windows per outer step.")
    prior_weight: float = Field(
        default=0.01,
        ge=0,
        description="Weight of a weak prior pulling s0 to 2 m and T to 1.4 s (in the loss and the "
        "selection); decides the references when the data span too few speeds to identify them.",
    )


class GBIRLSelection(_Group):
    """How the fitted candidates are chosen on the calibration data alone."""

    selection_restarts: int = Field(
        default=0,
        ge=0,
        le=20,
        description=(
            "Extra restarts from observed states in the selection score, at the points the "
            "IDM baseline's objective uses (1/(n+1), 2/(n+1), ... with at least 60 s left)."
        ),
    )
    tail_fraction: float = Field(
        default=0.3,
        ge=0,
        lt=1,
        description="Candidates are scored on the full calibration run plus a restart at this "
        "fraction from the end (the protocol's restart, rehearsed on calibration data); 0 = off.",
    )
    shrinkage: Literal["none", "holdout"] = Field(
        default="holdout",
        description=(
            "With an intent: how far the controller may move from it. 'holdout' fits once more "
            "on the first part of each calibration episode, scores blends u = w*u_GBIRL + "
            "(1-w)*u_intent (w in shrinkage_weights) on the rest, restarted from the observed "
            "state, and keeps the best w (see selection_margin) for the controller fitted on all "
            "of it (costs a second fit). 'none': w = 1."
        ),
    )
    shrinkage_weights: tuple[float, ...] = Field(
        default=(0.0, 0.25, 0.5, 0.75, 1.0),
        min_length=1,
        description="Candidate policy weights w for 'holdout' shrinkage (each in [0, 1]).",
    )
    holdout_fraction: float = Field(
        default=0.3,
        gt=0,
        lt=1,
        description="Share at the end of each calibration episode held out to choose w.",
    )
    holdout_last_episode: bool = Field(
        default=True,
        description=(
            "With several calibration episodes: make the holdout choices on all but the last "
            "and judge them on the last, whole, driven from its start, as a later run will be "
            "judged. With one episode, or when the others are too short: the end of each "
            "episode (holdout_fraction) is held out instead."
        ),
    )
    min_holdout_s: float = Field(
        default=5.0,
        ge=0,
        le=3600,
        description=(
            "With holdout shrinkage: the holdout choices (reaction time, policy weight, the "
            "intent's prior) are made only when the held-out parts last this long together "
            "[s]; shorter, the controller is its IDM intent (w = 0, no delay). Three seconds "
            "of one drive cannot tell a delay or a learned term apart from chance: with 10 s "
            "of data the intent alone was better on both shared files (docs/irl.md). 0: off "
            "(data too short to hold anything out then get w = 1)."
        ),
    )
    reaction_delays_s: tuple[float, ...] = Field(
        default=(0.0, 0.2, 0.4, 0.6),
        min_length=1,
        description=(
            "With holdout shrinkage: candidate reaction times [s]. The controller acts on what "
            "its driver perceived that long ago; the delay is chosen with the intent on the "
            "held-out part (each in [0, 2]; see selection_margin)."
        ),
    )
    intent_prior_strengths: tuple[float, ...] = Field(
        default=(0.0,),
        max_length=4,
        description=(
            "With holdout shrinkage: further strengths of the intent's textbook prior tried "
            "(without a delay) besides reward.intent_prior_strength, each in [0, 100]; one is "
            "kept only if its intent beats the configured one's on the held-out part by "
            "selection_margin (a driver who is not an IDM may need the prior off; see "
            "intent_prior_min_holdout_s). Each costs one more IDM search."
        ),
    )
    intent_prior_min_holdout_s: float = Field(
        default=60.0,
        ge=0,
        le=3600,
        description=(
            "The further intent_prior_strengths are tried only when the held-out parts last "
            "this long together [s]; shorter, they are not tried (a short held-out part "
            "cannot tell which prior a driver needs: below a minute the choice lost on "
            "OpenACC, docs/irl.md)."
        ),
    )
    intent_prior_on_whole_episode: bool = Field(
        default=False,
        description=(
            "Try the further intent_prior_strengths also when the choices are judged on a "
            "whole held-out episode (holdout_last_episode); off, because across a driver's "
            "runs that choice loses (docs/irl.md)."
        ),
    )
    selection_margin: float = Field(
        default=0.1,
        ge=0,
        lt=1,
        description=(
            "Holdout choices (reaction delay, policy weight) leave the simplest candidate (no "
            "delay, w = 0: the intent) only if the best one's held-out spacing RMSPE is this much "
            "lower (relative), when the end of each episode is held out (see "
            "whole_episode_margin)."
        ),
    )
    whole_episode_margin: float | None = Field(
        default=0.0,
        ge=0,
        lt=1,
        description=(
            "The selection margin when the choices are judged on a whole held-out episode "
            "(holdout_last_episode, several episodes): a whole later run is judged as the "
            "controller will be, on more data than the end of an episode, so it needs no "
            "guard against a lucky stretch (chosen by driver-held-out cross-validation across "
            "runs, docs/irl.md). None: selection_margin."
        ),
    )

    @model_validator(mode="after")
    def _check(self) -> GBIRLSelection:
        if any(not 0.0 <= w <= 1.0 for w in self.shrinkage_weights):
            raise ValueError("shrinkage_weights must lie in [0, 1]")
        if any(not 0.0 <= d <= 2.0 for d in self.reaction_delays_s):
            raise ValueError("reaction_delays_s must lie in [0, 2] s")
        if any(not 0.0 <= s <= 100.0 for s in self.intent_prior_strengths):
            raise ValueError("intent_prior_strengths must lie in [0, 100]")
        return self


_GROUPS: dict[str, type[_Group]] = {
    "inner": GBIRLInner,
    "reward": GBIRLReward,
    "outer": GBIRLOuter,
    "selection": GBIRLSelection,
}
# Options that only ever ran at these values; requests stored before they were removed still
# carry them (a job stores its resolved config), so they are accepted at exactly that value.
REMOVED_GBIRL_OPTIONS: dict[str, Any] = {
    "warm_iterations": 60,
    "plan_dt": None,
    "state_features": "inv_gap",
    "pattern_noise": 0.5,
    "pattern_uniform_fraction": 0.3,
    "optimizer": "adam",
    "loss": "both",
    "policy_loss": "mse",
    "window_stride_s": 12.5,
    "comfort_limits": "vehicle",
    "comfort_quantile": 0.995,
    "comfort_margin": 1.1,
}


class GBIRLConfig(_Base):
    """Gradient-based IRL around ADHDP value iteration (car following).

    Options are grouped by concern; a flat mapping (``{"restarts": 4}``, the form of requests
    stored before the grouping) is accepted and sorted into the groups.
    """

    inner: GBIRLInner = Field(default_factory=GBIRLInner)
    reward: GBIRLReward = Field(default_factory=GBIRLReward)
    outer: GBIRLOuter = Field(default_factory=GBIRLOuter)
    selection: GBIRLSelection = Field(default_factory=GBIRLSelection)
    safety_filter: bool = Field(
        default=True,
        description="Collision filter after the policy (trained with it, stored with it).",
    )
    safety_urgent_decel: float = Field(
        default=2.0,
        gt=0,
        le=9,
        description="Braking need [m/s^2] above which the filter takes over.",
    )

    @model_validator(mode="before")
    @classmethod
    def _group_flat_keys(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        out: dict[str, Any] = {}
        groups: dict[str, dict[str, Any]] = {}
        for key, value in data.items():
            if key in _GROUPS:
                given = value.model_dump() if isinstance(value, BaseModel) else value
                if not isinstance(given, Mapping):
                    out[key] = value  # let the field's own validation say what is wrong
                    continue
                groups.setdefault(key, {}).update(given)
            elif key in REMOVED_GBIRL_OPTIONS:
                _check_removed(key, value)
            else:
                group = _GROUP_OF.get(key)
                if group is None:
                    out[key] = value  # a top-level field, or unknown (rejected by extra="forbid")
                else:
                    groups.setdefault(group, {})[key] = value
        out.update(groups)
        return out

    @model_validator(mode="after")
    def _check(self) -> GBIRLConfig:
        if self.outer.refine > self.outer.restarts:
            raise ValueError("refine must be <= restarts")
        return self


_GROUP_OF = {name: group for group, model in _GROUPS.items() for name in model.model_fields}


def _check_removed(key: str, value: Any) -> None:
    kept = REMOVED_GBIRL_OPTIONS[key]
    same = (
        value == kept
        if not isinstance(kept, float) or isinstance(value, bool)
        else isinstance(value, int | float) and abs(float(value) - kept) <= 1e-12 * abs(kept)
    )
    if not same:
        raise ValueError(f"{key} was removed; only {kept!r}, the value it always had, is accepted")


class IDMConfig(_Base):
    """IDM calibrated per driver on closed-loop spacing (cross-entropy search).

    The defaults are the reference protocol's calibration (its search, its loop with the leader
    held over each step, IDM's own acceleration clip at ``a`` <= 4 m/s^2) plus restarts of the
    objective from observed states, which only act where at least a minute of data follows
    them; docs/irl.md, "The baseline on any data", says why."""

    max_accel: float = Field(
        default=4.0,
        gt=0,
        le=10,
        description="Vehicle acceleration limit [m/s^2] (4: the search box's largest a, so "
        "only IDM's own clip at a acts, as in the reference protocol).",
    )
    leader_motion: Literal["held", "ballistic"] = Field(
        default="held",
        description="How the recorded leader moves within a step of the calibration loop: "
        "'held' (its speed held over the step, the reference protocol's loop) or 'ballistic' "
        "(as in SUMO and the scoring loop).",
    )

    iterations: int = Field(default=25, ge=1, le=1000, description="Cross-entropy iterations.")
    population: int = Field(default=192, ge=8, le=10_000, description="Candidates per iteration.")
    elite: int = Field(
        default=20, ge=2, le=1000, description="Elite candidates kept per iteration."
    )
    restarts: int = Field(
        default=2,
        ge=0,
        le=20,
        description=(
            "Extra closed-loop runs in the calibration objective, restarted from the observed "
            "state at 1/(restarts+1), 2/(restarts+1), ... of each episode (0: the reference "
            "protocol's single run from the start)."
        ),
    )
    restart_min_s: float = Field(
        default=60.0, ge=0, description="A restart is used only if this many seconds remain."
    )
    search_restarts: int = Field(
        default=1, ge=1, le=20, description="Independent searches; the best calibration fit wins."
    )
    reaction_delay_s: float = Field(
        default=0.0,
        ge=0,
        le=2,
        description=(
            "Reaction time [s]: the IDM acts on the state perceived this long ago (0: the "
            "classic IDM, the baseline)."
        ),
    )
    prior_strength: float = Field(
        default=0.0,
        ge=0,
        le=100,
        description=(
            "Weight of a prior towards the textbook parameters (IDM_DEFAULT) in the calibration "
            "objective: spacing RMSPE + prior_strength * sum(((ln p - ln p_default) / "
            "ln(hi/lo))^2), a MAP estimate (0: the classic calibration, the baseline)."
        ),
    )
    prior_form: Literal["additive", "relative"] = Field(
        default="additive",
        description=(
            "How the prior meets the error: 'additive' adds strength * penalty to the spacing "
            "RMSPE; 'relative' multiplies the RMSPE by exp(strength * penalty), i.e. minimises "
            "ln RMSPE + strength * penalty (the posterior when the error's scale is unknown), "
            "so the prior weighs less where the data are fitted closely."
        ),
    )

    prior_per_s: float | None = Field(
        default=None,
        gt=0,
        le=3600,
        description=(
            "When set, prior_strength is the prior's weight for this many seconds of data and "
            "falls in proportion to the data's length beyond it (None: a fixed weight)."
        ),
    )

    @model_validator(mode="after")
    def _check(self) -> IDMConfig:
        if self.elite >= self.population:
            raise ValueError("elite must be < population")
        return self


class IDMDefaultConfig(_Base):
    """IDM with textbook parameters (v0 33.3, T 1.5, s0 2.0, a 1.0, b 1.5); nothing is fitted."""

    v0: float = Field(default=33.3, gt=0, description="Desired speed [m/s].")
    T: float = Field(default=1.5, gt=0, description="Time headway [s].")
    s0: float = Field(default=2.0, ge=0, description="Jam distance [m].")
    a: float = Field(default=1.0, gt=0, description="Maximum acceleration [m/s^2].")
    b: float = Field(default=1.5, gt=0, description="Comfortable deceleration [m/s^2].")


class BCConfig(_Base):
    """Behavioural cloning: MLP regressing the expert's acceleration from the state."""

    hidden: int = Field(default=32, ge=2, le=1024, description="Hidden units per layer.")
    layers: int = Field(default=2, ge=1, le=6, description="Hidden layers.")
    epochs: int = Field(default=400, ge=1, le=100_000, description="Full-batch Adam epochs.")
    lr: float = Field(default=3e-3, gt=0, le=1, description="Adam learning rate.")
    weight_decay: float = Field(default=1e-4, ge=0, description="L2 weight decay.")


class VDPConfig(BaseModel):
    """Van der Pol reproduction (thesis Table 4) plus IRL from the expert demonstration."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    seed: int = Field(default=0, ge=0, description="Seed of the pattern draws.")
    n_patterns: int = Field(default=1000, ge=10, description="Random patterns (Table 4: 1000).")
    iterations: int = Field(default=200, ge=1, description="Value iterations (Table 4: 200).")
    tol: float = Field(default=1e-4, gt=0, description="Convergence threshold on ||dW|| (Table 4).")
    dt: float = Field(default=0.01, gt=0, description="Euler step [s].")
    mu: float = Field(default=1.0, ge=0, description="Van der Pol nonlinearity.")
    gamma: float = Field(
        default=0.95, gt=0, lt=1, description="Discount (the thesis leaves it open)."
    )
    q: tuple[float, float] = Field(default=(5000.0, 2500.0), description="Expert state weights.")
    r: float = Field(default=100.0, gt=0, description="Control weight (fixed: fixes the scale).")
    q_init: tuple[float, float] = Field(
        default=(500.0, 8000.0), description="IRL initial state weights."
    )
    irl_steps: int = Field(default=150, ge=0, description="Outer Adam steps.")
    irl_lr: float = Field(default=0.1, gt=0, description="Outer learning rate on log-weights.")
    horizon_s: float = Field(default=10.0, gt=0, description="Regulation trajectory length [s].")
