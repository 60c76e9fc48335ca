"""A ball held on the palm, closed loop, with a rig's observer settings (issue 14): does the
observer disturb a ball truly at rest?

    python benchmarks/observer_hold.py --config fixtures/sim_contain_nogate.toml --seeds 12 --hold-s 12

A review's check of the contact release (7f64acc): the ball dropped 10 cm onto the goal
(0.6, 0, 0.12 m, at rest), the default deployment (Thresholds: palm, catch, juggle), no
pokes, noise ``default_rng(seed)`` for seed 0..N-1, the episode held to ``--hold-s`` (no
success hold ends it). Only the config's ``[observer]`` table is used (its pokes are not:
the ball is to rest). Per seed and in total, from 1.5 s on (the ball is palmed by about
1.1 s): seconds truly at rest (the truth's contact flag), the observer's contact releases
and poke detections, controller mode switches, the largest true height of the ball above
the blade [mm] and the largest error of the estimate's speed along the blade normal [m/s]
(truth at the observer's own sample times). Before the fix (2.5 sigmas over 2 frames) the
review counted 46 releases in 125 s of rest, palm -> catch on 4 of 12 seeds, one ball struck
105 mm up.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402

from pipeline.camera import default_stereo  # noqa: E402
from pipeline.errors import ConfigError  # noqa: E402
from pipeline.params import SimConfig, config_from_toml  # noqa: E402
from pipeline.robot import blade_normal  # noqa: E402
from pipeline.segments import concat  # noqa: E402
from pipeline.simulator import EpisodeRunner  # noqa: E402
from pipeline.thresholdsfile import Thresholds  # noqa: E402

DROP = np.array([0.6, 0.0, 0.12, 0.0, 0.0, 0.0])
SETTLED_S = 1.5


def hold(cfg: SimConfig, seed: int) -> dict:
    """The figures of one held drop (module docstring)."""
    run = EpisodeRunner(cfg, default_stereo(cfg.cameras), Thresholds(), np.random.default_rng(seed), initial=DROP)
    segs = list(run.segments())
    tr, md, ob = concat(segs, "truth"), concat(segs, "modes"), concat(segs, "observer")
    r = cfg.physics.ball_radius_m
    late = tr["t_s"] > SETTLED_S
    h = np.array([blade_normal(*q) @ p - r for q, p in zip(tr["q_rad"][late], tr["pos_m"][late])])
    j = np.searchsorted(tr["t_s"], ob["t_s"]).clip(0, len(tr) - 1)
    keep = ob["t_s"] > SETTLED_S
    vn = [abs(blade_normal(*tr["q_rad"][k]) @ (v - tr["vel_mps"][k])) for k, v in zip(j[keep], ob["vel_mps"][keep])]
    o = run.ob[0]
    dt = float(np.median(np.diff(tr["t_s"])))
    return {"rest_s": float(np.sum(tr["contact"][late]) * dt), "releases": int(o["n_released"]),
            "pokes": int(o["n_pokes"]), "switches": int(np.sum(md["switched"][md["t_s"] > SETTLED_S])),
            "max_h_mm": float(h.max() * 1000), "max_vn_err": float(max(vn) if vn else 0.0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=None, help="simulator TOML whose [observer] is used (default: the defaults)")
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--hold-s", type=float, default=12.0)
    args = ap.parse_args(argv)
    base = SimConfig()
    if args.config:
        try:
            with open(args.config, encoding="utf-8") as f:
                base = config_from_toml(f.read(), args.config)
        except (OSError, ConfigError) as exc:
            print(f"observer_hold: {exc}", file=sys.stderr)
            return 2
    cfg = dataclasses.replace(SimConfig(), frames=False, observer=base.observer)
    cfg = dataclasses.replace(cfg, episode=cfg.episode._replace(success_hold_s=1e6, timeout_s=args.hold_s))
    o = cfg.observer
    print(f"{args.config or 'defaults'}: observer release {o.contact_release_sigmas} sigmas over "
          f"{o.contact_release_frames:.0f} frames, poke gate {o.poke_gate}; {args.seeds} drops held {args.hold_s} s")
    rows = [hold(cfg, seed) for seed in range(args.seeds)]
    for seed, x in enumerate(rows):
        print(f"  seed {seed:3d}: at rest {x['rest_s']:7.1f} s, releases {x['releases']:3d}, pokes {x['pokes']:3d}, "
              f"switches {x['switches']:3d}, highest {x['max_h_mm']:5.0f} mm, |v_n error| max {x['max_vn_err']:.2f} m/s")
    rest = sum(x["rest_s"] for x in rows)
    rel = sum(x["releases"] for x in rows)
    print(f"total: at rest {rest:.1f} s, releases {rel} ({rel / rest if rest else 0:.4f}/s), pokes "
          f"{sum(x['pokes'] for x in rows)}, switches {sum(x['switches'] for x in rows)} "
          f"(on {sum(x['switches'] > 0 for x in rows)} of {len(rows)} seeds), highest "
          f"{max(x['max_h_mm'] for x in rows):.0f} mm, |v_n error| max {max(x['max_vn_err'] for x in rows):.2f} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
