"""Automatic deployment (issue 15, item 3): the search space over a deployment's set points
and gains, a candidate deployment from a point of it, and the closed-loop score of a
candidate on fixed throws.

- ``SEARCH``: per law, the behaviour keys searched and their ranges (``search_space(spec)``
  names them ``<behaviour>.<key>`` for the behaviours of a base deployment; keys a law does
  not have are never proposed). Palm's follow-through time constant is searched as well as
  its gains: with fitted domains palm runs nearly all of a plain-workspace episode, and its
  settling at rest is limited by the estimate's noise in the reference, which that constant
  filters. Palm's absorbing term (its gain ``absorb_kappa`` from 0, the passive palm of
  every hand-tuned file, and its window ``absorb_window_m``; pipeline.mirror.absorb_into)
  is searched too: it shortens the bounce-down under the blade. Its window from 0.15 m:
  the 25 Hz servo lags the term's profile by about kappa v^2 / (H omega^2), as large as the
  whole rise (4/27) kappa H for windows of a few cm, where the blade barely moves (README,
  "Palm's absorbing term"). ``base_point(spec, robot)`` is the base's own value of every
  searched key (a follow-through left to the robot's default at that default), the first
  candidate.
- ``candidate(spec, point)``: the base deployment with those keys replaced, validated by
  dumping and parsing it back (pipeline.deployment), so every candidate is a valid file.
- ``score(cfg, spec, seed, episodes)``: the candidate in the simulated rig on default throws
  ``default_rng([seed, episode])`` (the same throws for every candidate: paired), noisy
  sensing; the task's success is ``placed`` with a cup in the workspace, else ``success``.
  ``Score.value`` orders candidates by success first, then time to goal. Two objectives
  (``OBJECTIVES``): "success-then-time" (the default) is successes / n plus (1 - median
  time / timeout) / (n + 1), so no time gain outweighs one more success and time only
  breaks ties; "time-to-goal" is the mean over the throws of 1 - time to goal / timeout, a
  failure counted as taking the whole timeout (0), so a failure still costs about as much
  as a whole timeout of time, but time gains at equal success count in full.

- ``fit_domains(spec, cfg, refit)``: the candidate's domains fitted from probe runs of each
  bounded behaviour (pipeline.domainfit, the same rule as bench_domainfit), so a candidate
  is scored with domains fitted to its own laws, not the base's.

Pure computation (the simulator in the loop, no file I/O); ingest.stages.deploy runs the
search (optuna) and writes the files.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable

import numpy as np

from .camera import default_stereo
from .controller import deployment_law
from .deployment import DeploymentSpec, dump_deployment, load_deployment
from .errors import DeploymentError
from .outcomes import task_outcome
from .params import Robot, SimConfig
from .simulator import EpisodeRunner

# law -> key -> (low, high): the ranges searched (the deployment file's own ranges are wider)
SEARCH = {
    "toss": {"apex_m": (0.2, 0.8), "pop_mps": (2.0, 6.0), "lead_s": (0.03, 0.2)},
    "place": {"kp_radpm": (0.1, 0.6), "kd_radspm": (0.1, 0.5), "step_m": (0.02, 0.1)},
    "palm": {"kp_radpm": (0.1, 0.6), "kd_radspm": (0.1, 0.5), "follow_through_tau_s": (0.08, 0.3),
             "absorb_kappa": (0.0, 0.45), "absorb_window_m": (0.15, 0.4)},
    "catch": {"apex_m": (0.05, 0.2), "kp_radpm": (0.1, 0.5), "kd_radspm": (0.1, 0.4)},
    "juggle": {"apex_m": (0.4, 1.0)},
}


def search_space(spec: DeploymentSpec, robot: Robot | None = None) -> dict[str, tuple[float, float]]:
    """``<behaviour>.<key>`` -> (low, high) for every behaviour of spec whose law SEARCH lists.
    With ``robot``, a range that does not hold the base's own value (base_point: e.g. a
    follow-through left to the robot's 0.03 s) is widened to it, so that the base is always a
    point of the space, the search's first candidate; every shipped base lies inside SEARCH."""
    space = {f"{b.name}.{k}": rng for b in spec.behaviours for k, rng in SEARCH.get(b.law, {}).items()}
    if robot is None:
        return space
    first = base_point(spec, robot)
    return {k: (min(lo, first[k]), max(hi, first[k])) for k, (lo, hi) in space.items()}


def base_point(spec: DeploymentSpec, robot: Robot) -> dict[str, float]:
    """The base's value of every key of search_space(spec): the search's first candidate; a
    follow-through constant the behaviour leaves to the robot (None) is the robot's."""
    by = {b.name: b for b in spec.behaviours}
    defaults = {"follow_through_tau_s": robot.follow_through_tau_s,
                "follow_through_rate_radps": robot.follow_through_rate_max_radps}
    out = {}
    for key in search_space(spec):
        name, field = key.split(".", 1)
        v = getattr(by[name], field)
        out[key] = float(defaults[field] if v is None else v)
    return out


def candidate(spec: DeploymentSpec, point: dict[str, float]) -> DeploymentSpec:
    """spec with the searched keys of ``point`` (``<behaviour>.<key>`` -> value) replaced;
    DeploymentError for a key outside search_space(spec) or a value the file refuses."""
    space = search_space(spec)
    unknown = sorted(set(point) - set(space))
    if unknown:
        raise DeploymentError(f"deploy: keys {unknown} are not searched; expected some of {sorted(space)}")
    by_name: dict[str, dict[str, float]] = {}
    for key, v in point.items():
        name, field = key.split(".", 1)
        by_name.setdefault(name, {})[field] = float(v)
    out = dataclasses.replace(spec, behaviours=tuple(
        dataclasses.replace(b, **by_name.get(b.name, {})) for b in spec.behaviours))
    return load_deployment(dump_deployment(out))[0]


@dataclasses.dataclass(frozen=True)
class DomainRefit:
    """Per-candidate domain fits: ``probes`` probe episodes per bounded behaviour, episode i
    from default_rng([seed, i]) (the same probes for every candidate), fitted at ``target``;
    the probes are poked at ``pokes_hz`` per second (the rig's configured rate, as
    ``dpp simulate --probe`` runs them, whatever rate the scored throws use)."""

    probes: int
    seed: int
    target: float = 0.9
    pokes_hz: float = 0.0


def fit_domains(spec: DeploymentSpec, cfg: SimConfig, refit: DomainRefit) -> tuple[DeploymentSpec, dict[str, str]]:
    """spec with the domain of each bounded behaviour (of a law with a probe preset) fitted
    from its probes (pipeline.domainfit.fit_behaviour above its chain_floor, frames off: the
    rule of benchmarks/bench_domainfit.py); a behaviour the
    evidence gives no box keeps its domain, and so does a containing behaviour whose chosen box
    fails its certification on the held-out probes (pipeline.containfit.UncertifiedFit, split
    by ``refit.seed``): only a certified box is deployed. Returns (the spec, behaviour -> "fitted" or
    "kept: why")."""
    from .domainfit import chain_floor, domain_shape, fit_behaviour, probe_behaviour
    from .errors import DppError
    from .fit import FitConfig
    from .params import PROBE_PRESETS

    pcfg = dataclasses.replace(cfg, frames=False, pokes=cfg.pokes._replace(rate_hz=refit.pokes_hz))
    fitted, what = {}, {}
    for b in spec.behaviours:
        shape = domain_shape(spec, b.name)
        if not shape or b.law not in PROBE_PRESETS:
            continue
        probes = probe_behaviour(spec, b.name, pcfg, refit.probes, refit.seed)
        try:
            fitted[b.name], _fit = fit_behaviour(probes, shape, FitConfig(target=refit.target),
                                                 chain_floor(spec, b.name, pcfg))
            what[b.name] = "fitted"
        except DppError as exc:
            what[b.name] = f"kept: {exc}"
    return spec.with_domains(fitted), what


@dataclasses.dataclass(frozen=True)
class Score:
    """A candidate's closed-loop result on n throws: successes, the median time to the goal
    of the successful episodes [s] (NaN without any), the outcome counts and the value
    that orders candidates (module docstring)."""

    n: int
    successes: int
    median_time_s: float
    outcomes: dict
    value: float

    @property
    def rate(self) -> float:
        return self.successes / self.n if self.n else math.nan


def task_success(cfg: SimConfig) -> str:
    """The outcome that counts as the task done: placed with a cup, else success."""
    return task_outcome(cfg.workspace.cup is not None)


def run_throws(cfg: SimConfig, spec: DeploymentSpec, seed: int, episodes: Iterable[int]) -> list[tuple[int, str, float]]:
    """(episode, outcome, duration [s]) of default throws default_rng([seed, episode]) under spec."""
    law = deployment_law(spec, cfg.deployment, cfg.physics, cfg.robot, boxes=cfg.workspace.array())
    calib = default_stereo(cfg.cameras)
    out = []
    for ep in episodes:
        run = EpisodeRunner(cfg, calib, law, np.random.default_rng([seed, ep]), episode=ep)
        for _ in run.segments():
            pass
        res = run.result()
        out.append((ep, res.outcome, res.duration_s))
    return out


OBJECTIVES = ("success-then-time", "time-to-goal")


def score(cfg: SimConfig, rows: list[tuple[int, str, float]], objective: str = OBJECTIVES[0]) -> Score:
    """The Score of the rows run_throws returned, its value by ``objective`` (module docstring)."""
    if objective not in OBJECTIVES:
        raise DeploymentError(f"deploy: objective expected one of {', '.join(OBJECTIVES)}, got {objective!r}")
    goal = task_success(cfg)
    times = [d for _e, o, d in rows if o == goal]
    n, k = len(rows), len(times)
    med = float(np.median(times)) if times else math.nan
    counts: dict[str, int] = {}
    for _e, o, _d in rows:
        counts[o] = counts.get(o, 0) + 1
    timeout = cfg.episode.timeout_s
    if objective == "time-to-goal":
        value = sum(1.0 - t / timeout for t in times) / n if n else math.nan
    else:
        t_frac = (1.0 - med / timeout) if times else 0.0
        value = k / n + t_frac / (n + 1) if n else math.nan
    return Score(n, k, med, dict(sorted(counts.items())), value)
