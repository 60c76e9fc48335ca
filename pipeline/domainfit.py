"""Per-behaviour domain fits of a deployment (issue 14 item 3): each behaviour's own
feature box about its own goal, from probe runs, with the fit's evidence rules.

``probe_behaviour(spec, name, cfg, n, seed)`` runs ``n`` in-memory probe episodes of one
behaviour of a deployment alone (the observer in the loop, no frames unless cfg has
them): start states with features (about the behaviour's own goal) uniform over the probe
preset of its law (pipeline.params.PROBE_PRESETS), a state outside the behaviour's safe
set (pipeline.safety, for a safe behaviour) not run but counted. Every drawn episode is
counted once, as evidence or in one count of why not: the evidence of an episode is the
TRUE state (truth interpolated) at the behaviour's first invocation, the first mode sample
after the observer's lock-on hold, as dpp fit scores a probe (pipeline.probefit.truth_check);
a ball lost during the lock-on (``n_lockon_lost``) or never handed to the behaviour
(``n_never_ran``) is no evidence of it, nor is one whose first invocation starts already
inside the domain of the behaviour it hands over to (``n_in_target``; dpp fit sets such
catch invocations apart the same way). An invocation succeeds when the TRUE ball, from its
start on, reaches that handover's domain (its handover in pipeline.chain: the first
behaviour in priority order whose domain contains its goal; features about that
behaviour's goal) or, for the task-goal behaviour, when the episode ends in the task's
outcome (``placed`` with a cup, else ``success``).

The laws of ``HANDOVER_LAWS`` (place, toss and the containing bat) are probed from the
states the composite hands them, not from a uniform draw about their goal (their uniform
starts put a resting ball where no blade holds it, or drop it from heights and speeds the
composite never hands them; a bat is handed only balls escaping the reach, which a uniform
draw about its goal seldom makes, so probe it in a rig with outward pokes): probe episode i
runs the deployment itself on the default throw default_rng([seed, i]), with that
behaviour's domain widened to its law's probe preset box (so that it is handed states
beyond its present domain), until the behaviour first runs; from there on
the behaviour runs alone (``hand_over``: the observer, the controller's state, the arm and
the ball as the composite left them) for at most the preset's timeout. Its evidence is the
truth at that first invocation, its success judged from then on as for every probe; a
throw the composite never hands to the behaviour is counted (``n_not_handed``). The fitted
box of place and toss (``CAPPED_LAWS``) may not exceed the box they were probed in
(``BehaviourProbes.probed``, ``probed_box``): the composite hands them the ball where its
*estimate* enters that box, so the truth at the hand-over spills a little beyond it
(estimate error) and piles up at its edge; a box fitted out there would take balls the
composite never handed them in the probes (uncapped, toss's box reached phi 0.15 m for a
probed 0.12 m and place's eta 8.4 J/kg for a probed 3 J/kg, and the cup task placed 77 %:
README). A capped behaviour that hands over to another capped one (the cup's place, to the
toss: ``fitted_first``) is probed after it, in the deployment with that handover's fitted
domain (``spec.with_domains``): the composite hands it the ball under the domain it will run
with, and its success is the true ball reaching the box it will really hand over to, not the
hand-set one. The other handover probes (the bat, ``handover=True``) are not capped. Any
other behaviour is probed the same way with ``handover=True`` (the beam task's ferry and the
behaviours after it, which receive far-side balls only from the composite), and ``throws``
(centre x, y [m], radius [m]) moves the composite's throws into a disc about that centre:
throw i is then drawn from default_rng([seed, i, 1]) (pipeline.simulator.draw_throw) and the
episode's noise from default_rng([seed, i]), exactly as benchmarks/bench_workspace.py draws
its throw i, so such a probe starts from the figure's own throw distribution.

A containing behaviour (``contain``, the bat) is probed from its invocations across the
episode, and in pairs. Its invocations recur (every poke that sends a ball out of reach
starts one), and the first of an episode is mostly the benign one on the thrown ball: on
100 deployed throws of the containment rig 87 first invocations against 445 later ones, a
quarter of the later ones outside the box of the first ones (faster: kappa up to 1.46 m/s
against 0.49; README). So probe episode i first runs its composite episode to the end and counts the
invocations it starts (``count_invocations``), then hands over at one of them drawn
uniform (``drawn_invocation``, from default_rng([seed, i, 2])), the episode run again
from the same generators to that invocation's start; a throw with none is counted as
never handed over. Each probe that is evidence is run once more, to the same hand-over,
and the state is handed to the chain (``chain_law``: the deployment without its
containing behaviours) for the same timeout; ``BehaviourProbes.chain_success`` is that arm's success,
scored by the same test (``_reach_index``), and ``BehaviourProbes.path_upper`` the largest
features of the true ball along the way to its success. Its box is fitted by pipeline.containfit's rule
(where it meets the target and beats the chain), not by the shell rule below, which is a
shell about the behaviour's goal and cuts off the far and fast balls a bat exists for.

``fit_behaviour(probes, shape, cfg, above)`` fits the box of the behaviour's domain shape
(the bounds its deployment sets: eta alone, or eta, phi and kappa) with pipeline.fit's
rules: the largest box whose invocations and whose outer shell (and each face of it, for
a 3-D box) reach the target with a one-sided Wilson lower bound, at least min_evidence /
min_shell invocations, else FitError; its bounds above ``above`` (``chain_floor``: the
goals of the behaviours that hand over to it stay inside, so the fitted domain keeps the
prepares chain, as dpp fit keeps K4 above juggle's goal). ``check_domain`` counts the true
success of fresh probes whose first invocation lies inside a box. What differs from dpp
fit: the evidence is the truth at each invocation's start, not the re-estimated state
(the dataset path is the honest fit's; a probe runs one behaviour, so one invocation per
episode). Pure computation.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import camera as cam
from .chain import chain_report
from .composition import Box, deployment_rule
from .composition import goal_in
from .containfit import CERTIFY_STREAM, fit_contain_box
from .controller import CONTROL_STATE_DTYPE, deployment_law
from .deployment import DOMAIN_KEYS, DeploymentSpec
from .features import HOLD
from .fit import DomainFit, FitConfig, FitError, fit_catch_box, fit_palm
from .outcomes import LOSS_OUTCOMES, task_outcome
from .params import PROBE_PRESETS, SimConfig
from .safety import behaviour_is_safe
from .simulator import EpisodeRunner, draw_throw
from .stats import wilson_interval


@dataclasses.dataclass(frozen=True)
class BehaviourProbes:
    """Probe evidence of one behaviour: features (n, 3) eta [J/kg], phi [m], kappa [m/s]
    of the true states at its invocations' starts about its own goal, success (n,) bool;
    and the drawn episodes that are no evidence (module docstring): started outside its
    safe set (not run), lost during the lock-on, never ran, started inside the target."""

    name: str
    features: np.ndarray
    success: np.ndarray
    n_unsafe: int
    n_lockon_lost: int = 0
    n_never_ran: int = 0
    n_in_target: int = 0
    n_not_handed: int = 0  # handover probes: the composite's throw never reached the behaviour
    #: a containing behaviour's paired probes: (n,) bool, the chain's success from the same
    #: hand-over (pipeline.containfit); None for every other behaviour
    chain_success: np.ndarray | None = None
    #: ... and (n, 3) the largest eta, phi, kappa (about its goal) of the true ball from each
    #: start until it reached the handover's domain (to the end when it never did): the path
    #: its domain must hold for the success to be its own in the composite
    path_upper: np.ndarray | None = None
    #: the box (eta [J/kg], phi [m], kappa [m/s]) a fitted domain may not exceed: the one the
    #: behaviour was probed in, for the laws of CAPPED_LAWS (module docstring); else unbounded
    probed: tuple[float, float, float] = (math.inf, math.inf, math.inf)
    #: the seed the probes were drawn from (episode i from default_rng([seed, i])); a
    #: containing behaviour's fit splits its probes into search and certification by
    #: default_rng([seed, CERTIFY_STREAM]) (fit_behaviour); None: the fit's fixed split
    seed: int | None = None

    @property
    def n_drawn(self) -> int:
        """Every episode drawn: the evidence and each count of why not."""
        return (len(self.success) + self.n_unsafe + self.n_lockon_lost + self.n_never_ran + self.n_in_target
                + self.n_not_handed)


#: laws probed from the composite's own handovers (module docstring)
HANDOVER_LAWS = frozenset({"place", "toss", "bat"})
#: handover-probed laws whose fitted box is capped at the box they were probed in (module docstring)
CAPPED_LAWS = frozenset({"place", "toss"})
HANDOVER_SEGMENT_S = 0.01  # the composite's stretches while it is watched for the hand-over [s]


def probed_box(spec: DeploymentSpec, name: str) -> tuple[float, float, float]:
    """The box (eta [J/kg], phi [m], kappa [m/s]) behaviour ``name`` is widened to for its
    handover probes: its law's probe preset box in the features its domain bounds."""
    row = next(b for b in spec.behaviours if b.name == name)
    pre = PROBE_PRESETS[row.law]
    return tuple(v if math.isfinite(u) else math.inf
                 for v, u in zip((pre.eta_max_jpkg, pre.phi_max_m, pre.kappa_max_mps), row.domain.upper()))


def handover_law(spec: DeploymentSpec, name: str, cfg: SimConfig):
    """The deployment's own law with behaviour ``name``'s domain widened to its law's probe
    preset box (the features it bounds, ``probed_box``), and that behaviour's row in it."""
    wspec = spec.with_domains({name: Box(*probed_box(spec, name))})
    law = deployment_law(wspec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    return law, [b.name for b in law.rule.order].index(name)


def _starts(seg, index: int, prev: int) -> tuple[np.ndarray, int]:
    """The times [s] of the mode samples of segment ``seg`` that start an invocation of row
    ``index`` (its sample after one of another row; ``prev``: the row of the sample before
    the segment, -1 for none), and the row of its last sample."""
    b, t = seg.modes["behaviour"], seg.modes["t_s"]
    mine = t[(b == index) & (np.concatenate(([prev], b[:-1])) != index)]
    return mine, int(b[-1]) if len(b) else prev


def count_invocations(run: EpisodeRunner, index: int) -> int:
    """Run the composite episode ``run`` to its end; the number of invocations of its row
    ``index`` that started."""
    k, prev = 0, -1
    for seg in run.segments(HANDOVER_SEGMENT_S):
        mine, prev = _starts(seg, index, prev)
        k += len(mine)
    return k


def hand_over(run: EpisodeRunner, index: int, law, timeout_s: float, nth: int = 1) -> tuple[list, float]:
    """Run the composite episode ``run`` until the ``nth`` invocation of its row ``index``
    starts (1: its first run), then that behaviour alone (``law``, a probe law:
    EpisodeRunner.hand_to) for at most ``timeout_s`` [s] to the episode's end. Returns
    (every segment, the time [s] of the hand-over's mode sample), the time NaN when no such
    invocation started (then the episode has ended)."""
    segs, prev, seen = [], -1, 0
    for seg in run.segments(HANDOVER_SEGMENT_S):
        segs.append(seg)
        mine, prev = _starts(seg, index, prev)
        if seen + len(mine) >= nth:
            run.hand_to(law, timeout_s)
            segs.extend(run.segments())
            return segs, float(mine[nth - seen - 1])
        seen += len(mine)
    return segs, math.nan


def drawn_invocation(count: int, seed: int, ep: int) -> int:
    """The invocation (1 .. count) probe episode ``ep`` of a containing behaviour hands over
    at: uniform among the ``count`` its composite episode starts, from default_rng([seed,
    ep, 2]) (module docstring); 0 when there are none."""
    return 1 + int(np.random.default_rng([seed, ep, 2]).integers(count)) if count > 0 else 0


def _features(p, v, goal, g: float) -> np.ndarray:
    """(n, 3) eta, phi, kappa of positions p (n, 3), velocities v (n, 3) about goal (3,)."""
    eta = g * (p[:, 2] - goal[2]) + 0.5 * v[:, 2] ** 2
    return np.column_stack([eta, np.hypot(p[:, 0] - goal[0], p[:, 1] - goal[1]), np.hypot(v[:, 0], v[:, 1])])


def probe_behaviour(spec: DeploymentSpec, name: str, cfg: SimConfig, n: int, seed: int,
                    handover: bool | None = None,
                    throws: tuple[float, float, float] | None = None, first: int = 0) -> BehaviourProbes:
    """``n`` probe episodes of behaviour ``name`` (module docstring), episodes ``first`` to
    ``first + n - 1``; episode i draws from default_rng([seed, i]) (so probes split into
    ranges of episodes and concatenated, ``join_probes``, are the probes of the whole range). ``handover``: probe from the composite's handovers (default:
    for the laws of HANDOVER_LAWS); ``throws``: the composite's throw disc (centre x, y,
    radius [m]) for handover probes, default the config's throw about the goal. A
    containing behaviour (``contain``, probed from its handovers) is probed in pairs: each
    episode of evidence is run again to the same hand-over and given to the chain
    (``chain_law``), scored alike (``chain_success``; pipeline.containfit)."""
    rule = deployment_rule(spec, cfg.physics)
    order = {b.name: b for b in rule.order}
    row = next(b for b in spec.behaviours if b.name == name)
    to = chain_report(list(rule.order)).handovers.get(name)
    target = order[to] if to is not None else None
    boxes = cfg.workspace.array()
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, probe=name, boxes=boxes)
    full = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=boxes)
    safe_row = full.rule.table[[b.name for b in rule.order].index(name)]
    pcfg = dataclasses.replace(cfg, probe_behaviour=row.law, probe=PROBE_PRESETS[row.law],
                               deployment=cfg.deployment._replace(goal_x_m=row.goal_m[0], goal_y_m=row.goal_m[1],
                                                                  goal_z_m=row.goal_m[2]))
    calib = cam.default_stereo(cfg.cameras)
    g = cfg.physics.gravity_mps2
    done = task_outcome(cfg.workspace.cup is not None)
    sc = np.zeros(1, CONTROL_STATE_DTYPE)[0]
    feats, ok = [], []
    unsafe = lost = never = in_target = not_handed = 0
    handover = row.law in HANDOVER_LAWS if handover is None else handover
    paired = handover and row.contain
    chain, chain_ok, paths = (chain_law(spec, cfg) if paired else None), [], []
    if handover:
        hlaw, hindex = handover_law(spec, name, cfg)
    for ep in range(first, first + n):
        rng = np.random.default_rng([seed, ep])
        if handover:  # the default throw, the composite until it hands the ball over
            init = None if throws is None else draw_throw(cfg, np.random.default_rng([seed, ep, 1]), throws[:2],
                                                          throws[2])
            if paired:  # the composite's own episode first: how many invocations it starts
                nth = drawn_invocation(count_invocations(
                    EpisodeRunner(cfg, calib, hlaw, np.random.default_rng([seed, ep]), episode=ep, initial=init),
                    hindex), seed, ep)
                if nth == 0:
                    not_handed += 1
                    continue
            run = EpisodeRunner(cfg, calib, hlaw, rng, episode=ep, initial=init)
            segs, t0 = hand_over(run, hindex, law, pcfg.probe.timeout_s, nth if paired else 1)
            if t0 != t0:
                not_handed += 1
                continue
        else:
            run = EpisodeRunner(pcfg, calib, law, rng, episode=ep)
            if row.safe and not behaviour_is_safe(run.initial, safe_row, full.deployment, full.physics, full.robot,
                                                  full.limits, full.boxes, sc):
                unsafe += 1
                continue
            segs = list(run.segments())
        truth = np.concatenate([s.truth for s in segs])
        modes = np.concatenate([s.modes for s in segs])
        outcome = run.result().outcome
        if not handover:
            ran = modes["t_s"][modes["mode"] != HOLD]
            if len(ran) == 0:
                lost += int(outcome in LOSS_OUTCOMES)
                never += int(outcome not in LOSS_OUTCOMES)
                continue
            t0 = float(ran[0])
        x0 = np.array([np.interp(t0, truth["t_s"], c) for c in np.hstack((truth["pos_m"], truth["vel_mps"])).T])
        if target is None:
            success = outcome == done
        else:
            o = (target.orbit.x_m, target.orbit.y_m, target.orbit.z_m)
            if target.domain.contains(*_features(x0[None, :3], x0[None, 3:], o, g)[0]):
                in_target += 1
                continue
            success = _reach_index(truth, t0, target, g) >= 0
        if paired:  # the same episode to the same hand-over, then the chain (pipeline.containfit)
            again = EpisodeRunner(cfg, calib, hlaw, np.random.default_rng([seed, ep]), episode=ep, initial=init)
            csegs, ct0 = hand_over(again, hindex, chain, pcfg.probe.timeout_s, nth)
            if ct0 != t0:
                raise RuntimeError(f"{name}: paired probe {ep} reached the hand-over at {ct0} s, not {t0} s")
            chain_ok.append(again.result().outcome == done if target is None else
                            _reach_index(np.concatenate([s.truth for s in csegs]), t0, target, g) >= 0)
            paths.append(_path_upper(truth, t0, x0, row.goal_m, target, g))
        feats.append(_features(x0[None, :3], x0[None, 3:], row.goal_m, g)[0])
        ok.append(success)
    cap = probed_box(spec, name) if handover and row.law in CAPPED_LAWS else (math.inf,) * 3
    return BehaviourProbes(name, np.array(feats).reshape(-1, 3), np.array(ok, dtype=bool), unsafe, lost, never,
                           in_target, not_handed, probed=cap, seed=seed,
                           chain_success=np.array(chain_ok, dtype=bool) if paired else None,
                           path_upper=np.array(paths).reshape(-1, 3) if paired else None)


def join_probes(parts: list[BehaviourProbes]) -> BehaviourProbes:
    """The probes of consecutive episode ranges of one behaviour and seed (probe_behaviour's
    ``first``), in episode order, as one BehaviourProbes: the evidence concatenated, the
    counts summed."""
    if not parts:
        raise ValueError("join_probes: no parts")
    a = parts[0]
    if any(p.name != a.name or p.seed != a.seed or p.probed != a.probed
           or (p.chain_success is None) != (a.chain_success is None) for p in parts):
        raise ValueError("join_probes: parts of different behaviours, seeds or kinds")

    def cat(key):
        return None if getattr(a, key) is None else np.concatenate([getattr(p, key) for p in parts])

    return dataclasses.replace(
        a, features=np.concatenate([p.features for p in parts]).reshape(-1, 3), success=cat("success"),
        chain_success=cat("chain_success"),
        path_upper=None if a.path_upper is None else np.concatenate([p.path_upper for p in parts]).reshape(-1, 3),
        **{k: sum(getattr(p, k) for p in parts) for k in ("n_unsafe", "n_lockon_lost", "n_never_ran",
                                                           "n_in_target", "n_not_handed")})


def _reach_index(truth: np.ndarray, t0: float, target, g: float) -> int:
    """The index, among the truth samples from t0 [s] on, of the first whose features about
    the goal of behaviour ``target`` lie inside that behaviour's domain; -1 for none."""
    after = truth["t_s"] >= t0
    o = (target.orbit.x_m, target.orbit.y_m, target.orbit.z_m)
    f = _features(truth["pos_m"][after], truth["vel_mps"][after], o, g)
    return next((i for i, x in enumerate(f) if target.domain.contains(*x)), -1)


def _path_upper(truth: np.ndarray, t0: float, x0: np.ndarray, goal, target, g: float) -> np.ndarray:
    """(3,) the largest eta, phi, kappa about ``goal`` of the true ball from its state x0 (6,)
    at t0 [s] to its first sample in ``target``'s domain (to the end without one, or without
    a target)."""
    after = truth["t_s"] >= t0
    f = _features(np.vstack((x0[None, :3], truth["pos_m"][after])), np.vstack((x0[None, 3:], truth["vel_mps"][after])),
                  goal, g)
    end = _reach_index(truth, t0, target, g) if target is not None else -1
    return f[: end + 2 if end >= 0 else len(f)].max(axis=0)


def chain_law(spec: DeploymentSpec, cfg: SimConfig):
    """The law of the deployment without its containing behaviours: the chain a containing
    behaviour's paired probes hand the same state to."""
    plain = dataclasses.replace(spec, behaviours=tuple(b for b in spec.behaviours if not b.contain))
    return deployment_law(plain, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())


def fitted_first(spec: DeploymentSpec, cfg: SimConfig, names) -> dict[str, str]:
    """{behaviour: its handover} for the behaviours among ``names`` of CAPPED_LAWS whose
    handover is among ``names`` and of CAPPED_LAWS too: such a behaviour is probed in the
    deployment with its handover's fitted domain, so that one is fitted first (module
    docstring)."""
    rule = deployment_rule(spec, cfg.physics)
    law = {b.name: b.law for b in spec.behaviours}
    return {b: to for b, to in chain_report(list(rule.order)).handovers.items()
            if b in names and to in names and law[b] in CAPPED_LAWS and law[to] in CAPPED_LAWS}


def chain_floor(spec: DeploymentSpec, name: str, cfg: SimConfig) -> tuple[float, float, float]:
    """The upper bounds (eta [J/kg], phi [m], kappa [m/s]) of the goals, in the features of
    behaviour ``name``, of the behaviours that hand over to it in ``spec``'s chain: a fitted
    domain must lie above them to keep receiving the ball (0 where none does)."""
    rule = deployment_rule(spec, cfg.physics)
    order = {b.name: b for b in rule.order}
    floor = [0.0, 0.0, 0.0]
    for giver, to in chain_report(list(rule.order)).handovers.items():
        if to == name:
            floor = [max(f, u) for f, u in zip(floor, goal_in(order[giver], order[name]).upper())]
    return floor[0], floor[1], floor[2]


def domain_shape(spec: DeploymentSpec, name: str) -> tuple[str, ...]:
    """The bounded features of the behaviour's domain in its deployment (DOMAIN_KEYS order)."""
    b = next(b for b in spec.behaviours if b.name == name)
    return tuple(k for k, v in zip(DOMAIN_KEYS, b.domain.upper()) if math.isfinite(v))


def fit_behaviour(probes: BehaviourProbes, shape: tuple[str, ...], cfg: FitConfig = FitConfig(),
                  above: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  edge: str | None = None) -> tuple[Box, DomainFit]:
    """The fitted domain box of ``shape`` (("eta_jpkg",) or all three features) and its
    evidence, its bounds above ``above`` (eta [J/kg], phi [m], kappa [m/s]; chain_floor)
    and at most ``probes.probed`` (the box it was probed in, for CAPPED_LAWS); FitError when
    the evidence does not support one. Paired probes (a containing behaviour) are fitted by
    pipeline.containfit.fit_contain_box (a ContainFit, certified on held-out probes split by
    default_rng([probes.seed, CERTIFY_STREAM]); containfit.UncertifiedFit, a FitError, when
    the chosen box fails that certification, so no caller deploys it; ``edge``: its edge rule,
    containfit.EDGE_RULES, None the rule's default)."""
    f, s = probes.features, probes.success
    cap = probes.probed
    if probes.chain_success is not None:  # a containing behaviour: where it beats the chain
        if shape != DOMAIN_KEYS:
            raise FitError(f"behaviour {probes.name!r}: a containing behaviour's domain is fitted in eta, phi and "
                           f"kappa (pipeline.containfit); its deployment bounds {', '.join(shape) or 'nothing'}")
        split = None if probes.seed is None else np.random.default_rng([probes.seed, CERTIFY_STREAM])
        fit = fit_contain_box(f, s, probes.chain_success, cfg, above, cap, probes.name, probes.path_upper, rng=split,
                              **({} if edge is None else {"edge": edge}))
        return Box(*(fit.bounds[k] for k in DOMAIN_KEYS), labels=tuple(f"{probes.name}.{k}" for k in DOMAIN_KEYS)), fit
    if shape == ("eta_jpkg",):
        fit = fit_palm(f[:, 0], s, cfg, max_bound=cap[0], name=probes.name)
        if not fit.bounds["k1_jpkg"] > above[0]:
            raise FitError(f"behaviour {probes.name!r}: its largest valid domain eta < {fit.bounds['k1_jpkg']:.4g} "
                           f"J/kg does not contain the goal handed to it (eta {above[0]:.4g} J/kg)")
        return Box(fit.bounds["k1_jpkg"], labels=(f"{probes.name}.eta_jpkg", "", "")), fit
    if shape == DOMAIN_KEYS:
        fit = fit_catch_box(f[:, 1], f[:, 2], f[:, 0], s, cfg, min_bounds=(above[1], above[2], above[0]),
                            name=probes.name, max_bounds=(cap[1], cap[2], cap[0]))
        b = fit.bounds
        return Box(b["k4_jpkg"], b["k2_m"], b["k3_mps"], labels=tuple(f"{probes.name}.{k}" for k in DOMAIN_KEYS)), fit
    raise FitError(f"behaviour {probes.name!r}: fitting a domain bounded in {', '.join(shape) or 'nothing'} is not "
                   "supported; fit eta alone or eta, phi and kappa")


def check_domain(probes: BehaviourProbes, box: Box) -> tuple[int, int, tuple[float, float]]:
    """(successes, n, 95 % Wilson interval) of the probes started inside ``box``; with paths
    (a containing behaviour's probes) a success counts when its path stayed inside too."""
    inside = np.array([box.contains(*x) for x in probes.features], dtype=bool)
    ok = probes.success
    if probes.path_upper is not None:
        ok = ok & np.all(probes.path_upper < np.array(box.upper())[None, :], axis=1)
    k, n = int(ok[inside].sum()), int(inside.sum())
    return k, n, wilson_interval(k, n) if n else (math.nan, math.nan)
