"""``dpp evaluate``: the closed loop. Runs the same seeded random throws under two
thresholds files and compares the deployments episode by episode.

Episode i of both arms draws its throw from ``default_rng([seed, i])``, so the two arms
see identical throws (and identical pokes schedules up to where the controllers' actions
make the runs diverge). The comparison is paired: an exact McNemar test on the episodes
where exactly one arm succeeded, and an exact sign test on the time to rest of the
episodes both arms brought to rest.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.params import SimConfig
from pipeline.stats import mcnemar_exact, sign_test

from ingest import atomic
from ingest import strictjson
from ingest.deployment import DeploymentFile
from ingest.executors import executor_for
from ingest.stages.simulate import EpisodeRecord, SimSummary, simulate_batch
from ingest.thresholds import ThresholdsFile, read_thresholds


@dataclasses.dataclass(frozen=True)
class Arm:
    name: str
    thresholds_path: str  # the thresholds file, or the deployment file the arm ran
    deployment: bool  # True: thresholds_path is a deployment file
    summary: SimSummary
    episodes: list[EpisodeRecord]


def compare(a: list[EpisodeRecord], b: list[EpisodeRecord]) -> dict:
    """Paired comparison of two arms' episode results (same episode numbers)."""
    ia = {r.episode: r for r in a}
    ib = {r.episode: r for r in b}
    common = sorted(set(ia) & set(ib))
    sa = np.array([ia[e].outcome == "success" for e in common])
    sb = np.array([ib[e].outcome == "success" for e in common])
    a_only, b_only = int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
    both = [e for e, x, y in zip(common, sa, sb) if x and y]
    diffs = [ia[e].time_to_rest_s - ib[e].time_to_rest_s for e in both]
    return {"paired_episodes": len(common), "a_only_success": a_only, "b_only_success": b_only,
            "mcnemar_p": mcnemar_exact(a_only, b_only),
            "both_success": len(both), "median_rest_diff_s": float(np.median(diffs)) if diffs else float("nan"),
            "sign_test_p": sign_test(diffs)}


def _arm_stats(arm: Arm) -> dict:
    s = arm.summary
    rests = [r.time_to_rest_s for r in arm.episodes if r.outcome == "success"]
    n_sw = [r.n_switches for r in arm.episodes]
    return {"name": arm.name, "thresholds": arm.thresholds_path, "deployment": arm.deployment,
            "episodes": s.episodes, "outcomes": s.outcomes,
            "success_rate": s.success_rate, "success_interval": s.success_interval,
            "median_time_to_rest_s": s.median_time_to_rest_s,
            "time_to_rest_quartiles_s": [float(np.quantile(rests, q)) for q in (0.25, 0.75)] if rests else [],
            "switches_per_episode": float(np.mean(n_sw)) if n_sw else float("nan"),
            "recordings": s.out_dir}


def evaluate(a: str | os.PathLike | ThresholdsFile, b: str | os.PathLike | ThresholdsFile,
             out_dir: str | os.PathLike, episodes: int, seed: int, cfg: SimConfig, *, workers: int = 1,
             per_file: int = 10, progress: Callable[[int], None] | None = None, executor: Any = "local",
             ray_address: str | None = None,
             deployments: tuple[DeploymentFile | None, DeploymentFile | None] = (None, None)) -> dict:
    """Simulate both arms (thresholds files: paths, or ThresholdsFile already read) into
    out_dir/A and out_dir/B and write out_dir/evaluation.json. executor, ray_address: as
    for ``simulate.simulate_batch`` (one pool or Ray instance serves both arms).
    ``deployments``: per arm, a deployment file of N behaviours that arm's controller runs
    instead of its thresholds (which are then only recorded); the arm is named by it."""
    out = Path(out_dir)
    docs = [x if isinstance(x, ThresholdsFile) else read_thresholds(x) for x in (a, b)]
    arms = []
    # one pool for both arms; one local worker stays in-process (progress per episode)
    in_process = isinstance(executor, str) and executor == "local" and workers <= 1
    with contextlib.nullcontext(executor) if in_process else executor_for(executor, workers, ray_address) as ex:
        for name, doc, dep in zip(("A", "B"), docs, deployments):
            summary = simulate_batch(out / name, episodes, seed, cfg, doc, workers=workers, per_file=per_file,
                                     progress=progress, executor=ex, deployment=dep)
            arms.append(Arm(name, dep.path if dep is not None else doc.path, dep is not None, summary,
                            summary_episodes(summary)))
    result = {"seed": seed, "episodes": episodes, "pokes_rate_hz": cfg.pokes.rate_hz, "frames": cfg.frames,
              "throw_preset": cfg.throw_preset, "A": _arm_stats(arms[0]), "B": _arm_stats(arms[1]),
              "paired": compare(arms[0].episodes, arms[1].episodes)}
    atomic.write_text(out / "evaluation.json", strictjson.dumps(result, indent=2, sort_keys=True))
    result["path"] = str(out / "evaluation.json")
    return result


def summary_episodes(summary: SimSummary) -> list[EpisodeRecord]:
    """Per-episode results of a finished batch (kept by simulate_batch)."""
    return list(summary.results)
