"""Per-behaviour domain fits of a deployment (issue 14 item 3): each behaviour's own
feature box about its own goal, from probe runs, with the fit's evidence rules.

``probe_behaviour(spec, name, cfg, n, seed)`` runs ``n`` in-memory probe episodes of one
behaviour of a deployment alone (the observer in the loop, no frames unless cfg has
them): start states with features (about the behaviour's own goal) uniform over the probe
preset of its law (pipeline.params.PROBE_PRESETS), a state outside the behaviour's safe
set (pipeline.safety, for a safe behaviour) not run but counted. An episode succeeds
when the TRUE ball reaches the domain of the behaviour it hands over to (its handover in
pipeline.chain: the first behaviour in priority order whose domain contains its goal;
features about that behaviour's goal) or, for the task-goal behaviour, when the episode
succeeds. Its evidence is the true features at the start.

``fit_behaviour(probes, shape, cfg)`` fits the box of the behaviour's domain shape (the
bounds its deployment sets: eta alone, or eta, phi and kappa) with pipeline.fit's rules:
the largest box whose invocations and whose outer shell (and each face of it, for a 3-D
box) reach the target with a one-sided Wilson lower bound, at least min_evidence /
min_shell invocations, else FitError. ``check_domain`` counts the true success of fresh
probes started inside a box. What differs from dpp fit: the evidence is the truth at the
start of each probe episode, not the re-estimated state at the start of each invocation
(a first step; the dataset path is the honest fit's). Pure computation.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import camera as cam
from .chain import chain_report
from .composition import Box, deployment_rule
from .controller import CONTROL_STATE_DTYPE, deployment_law
from .deployment import DOMAIN_KEYS, DeploymentSpec
from .fit import DomainFit, FitConfig, FitError, fit_catch_box, fit_palm
from .params import PROBE_PRESETS, SimConfig
from .safety import behaviour_is_safe
from .simulator import EpisodeRunner
from .stats import wilson_interval


@dataclasses.dataclass(frozen=True)
class BehaviourProbes:
    """Probe evidence of one behaviour: features (n, 3) eta [J/kg], phi [m], kappa [m/s]
    of the true start states about its own goal, success (n,) bool, and the number of start
    states drawn outside its safe set (not run)."""

    name: str
    features: np.ndarray
    success: np.ndarray
    n_unsafe: int


def _features(p, v, goal, g: float) -> np.ndarray:
    """(n, 3) eta, phi, kappa of positions p (n, 3), velocities v (n, 3) about goal (3,)."""
    eta = g * (p[:, 2] - goal[2]) + 0.5 * v[:, 2] ** 2
    return np.column_stack([eta, np.hypot(p[:, 0] - goal[0], p[:, 1] - goal[1]), np.hypot(v[:, 0], v[:, 1])])


def probe_behaviour(spec: DeploymentSpec, name: str, cfg: SimConfig, n: int, seed: int) -> BehaviourProbes:
    """``n`` probe episodes of behaviour ``name`` (module docstring); episode i draws from
    default_rng([seed, i])."""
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
    sc = np.zeros(1, CONTROL_STATE_DTYPE)[0]
    feats, ok, unsafe = [], [], 0
    for ep in range(n):
        run = EpisodeRunner(pcfg, calib, law, np.random.default_rng([seed, ep]), episode=ep)
        b0 = run.initial
        if row.safe and not behaviour_is_safe(b0, safe_row, full.deployment, full.physics, full.robot, full.limits,
                                              full.boxes, sc):
            unsafe += 1
            continue
        truth = np.concatenate([s.truth for s in run.segments()])
        if target is None:
            success = run.result().outcome == "success"
        else:
            o = target.orbit
            f = _features(truth["pos_m"], truth["vel_mps"], (o.x_m, o.y_m, o.z_m), g)
            success = bool(np.any([target.domain.contains(*x) for x in f]))
        feats.append(_features(b0[None, :3], b0[None, 3:], row.goal_m, g)[0])
        ok.append(success)
    return BehaviourProbes(name, np.array(feats).reshape(-1, 3), np.array(ok, dtype=bool), unsafe)


def domain_shape(spec: DeploymentSpec, name: str) -> tuple[str, ...]:
    """The bounded features of the behaviour's domain in its deployment (DOMAIN_KEYS order)."""
    b = next(b for b in spec.behaviours if b.name == name)
    return tuple(k for k, v in zip(DOMAIN_KEYS, b.domain.upper()) if math.isfinite(v))


def fit_behaviour(probes: BehaviourProbes, shape: tuple[str, ...], cfg: FitConfig = FitConfig()) -> tuple[Box, DomainFit]:
    """The fitted domain box of ``shape`` (("eta_jpkg",) or all three features) and its
    evidence; FitError when the evidence does not support one."""
    f, s = probes.features, probes.success
    if shape == ("eta_jpkg",):
        fit = fit_palm(f[:, 0], s, cfg)
        return Box(fit.bounds["k1_jpkg"], labels=(f"{probes.name}.eta_jpkg", "", "")), fit
    if shape == DOMAIN_KEYS:
        fit = fit_catch_box(f[:, 1], f[:, 2], f[:, 0], s, cfg)
        b = fit.bounds
        return Box(b["k4_jpkg"], b["k2_m"], b["k3_mps"], labels=tuple(f"{probes.name}.{k}" for k in DOMAIN_KEYS)), fit
    raise FitError(f"behaviour {probes.name!r}: fitting a domain bounded in {', '.join(shape) or 'nothing'} is not "
                   "supported; fit eta alone or eta, phi and kappa")


def check_domain(probes: BehaviourProbes, box: Box) -> tuple[int, int, tuple[float, float]]:
    """(successes, n, 95 % Wilson interval) of the probes started inside ``box``."""
    inside = np.array([box.contains(*x) for x in probes.features], dtype=bool)
    k, n = int(probes.success[inside].sum()), int(inside.sum())
    return k, n, wilson_interval(k, n) if n else (math.nan, math.nan)
