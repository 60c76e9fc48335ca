"""``dpp fit``: K1-K4 with their intervals and evidence, from a dataset, into a thresholds file."""

from __future__ import annotations

import math

from pipeline.errors import ConfigError

from .common import json_flag, print_json, progress, quiet_flag, subcommand

FIT_RANGES = {"target": (0.0, 1.0, "a number strictly between 0 and 1"),
              "confidence": (0.5, 1.0, "a number strictly between 0.5 and 1"),
              "near_goal": (0.0, 1.0, "a distance in metres in (0, 1]"),
              "bootstrap": (10, 100_000, "an integer from 10 to 100000 (fewer resamples give no usable 95 % "
                                         "interval)"),
              "seed": (0, 2**63 - 1, "an integer >= 0")}


def _check_fit_args(args) -> None:
    for name, (lo, hi, what) in FIT_RANGES.items():
        v = getattr(args, name)
        if isinstance(lo, int):
            ok = lo <= v <= hi
        elif name == "near_goal":
            ok = math.isfinite(v) and lo < v <= hi
        else:
            ok = math.isfinite(v) and lo < v < hi
        if not ok:
            raise ConfigError(f"--{name.replace('_', '-')}: expected {what}, got {v}")


def cmd_fit(args) -> int:
    """Label every invocation of a behaviour in the dataset (probe and ordinary runs, whatever
    their duration; a ball lost during the observer's lock-on is counted apart, and invocations
    that start inside their target are not evidence) and fit K1 (largest palm domain) and the
    catch box (K2, K3, K4) of largest volume whose invocations succeed with a one-sided Wilson
    lower bound >= --target at --confidence, inside the domain, in its outer shell and in each
    face of it. K1 and the box are chosen together: juggle hands the ball to palm directly
    (bypassing catch) only when palm's evidence at juggle's goal energy supports it; the output
    gives every prepares edge and says which behaviour is bypassed or unreachable. Refuses with
    too little evidence, and refuses thresholds that break the prepares chain (see
    --allow-broken-chain). Writes --out (loaded unchanged by the live controller) with
    intervals, evidence, the chain, the dataset hash and the dpp version."""
    from ingest.stages.fit import FIT_STEPS, fit_dataset
    from pipeline.fit import FitConfig, FitError

    _check_fit_args(args)
    try:
        cfg = FitConfig(target=args.target, confidence=args.confidence, bootstrap=args.bootstrap)
    except FitError as exc:
        raise ConfigError(str(exc)) from None
    bar = progress(FIT_STEPS, args.quiet or args.json, "fit", "step")
    try:
        res = fit_dataset(args.dataset, args.out, cfg, near_goal_m=args.near_goal, seed=args.seed,
                          allow_broken_chain=args.allow_broken_chain, progress=bar.update)
    finally:
        bar.close()
    if args.json:
        print_json(res)
        return 1 if res["chain_problems"] else 0
    _print_fit(res)
    return 1 if res["chain_problems"] else 0


def _print_fit(res: dict) -> None:
    th, iv, ev = res["thresholds"], res["intervals"], res["evidence"]
    units = {"k1_jpkg": "J/kg", "k2_m": "m", "k3_mps": "m/s", "k4_jpkg": "J/kg"}
    print(f"fitted from {ev['runs']} runs (states from {ev['states_from']}; target {ev['target']}, "
          f"confidence {ev['confidence']}):")
    for k, v in th.items():
        lo, hi = iv.get(k, [float("nan")] * 2)
        print(f"  {k.split('_')[0].upper()} = {v:.4g} {units[k]}  (bootstrap 95 % {lo:.4g}-{hi:.4g})")
    for b in ("palm", "catch"):
        e = ev[b]
        print(f"  {b}: {e['successes']}/{e['inside']} inside (lower bound {e['lower_bound']:.3f}), "
              f"{e['shell_successes']}/{e['shell']} in the shell ({e['shell_lower_bound']:.3f}); "
              f"{e['evidence']} of {e['invocations']} invocations are evidence ({e['starts_in_target']} started "
              f"inside their target, {e['no_state_at_start']} without a state at the start; "
              f"{e['ends_in_loss']} ended with the ball lost)")
    lost = ev["lockon_losses"]
    print(f"  lost during the observer's lock-on (before any behaviour ran): {sum(lost.values())}"
          + (f" ({', '.join(f'{k}: {v}' for k, v in lost.items())})" if lost else ""))
    print(f"  route to the task goal: {res['route']}")
    for line in res["chain"]:
        print(f"  chain: {line}")
    for note in res["notes"]:
        print(f"  note: {note}")
    print(f"thresholds: {res['path']}  (the invocations are in the dataset's derived table 'invocations')")


def add_fit(sub) -> None:
    f = subcommand(sub, "fit", cmd_fit, "fit K1-K4 from a dataset into a thresholds file")
    f.add_argument("dataset", help="a dataset made by dpp ingest")
    f.add_argument("--out", required=True, help="thresholds JSON to write")
    f.add_argument("--target", type=float, default=0.95, help="required success rate, in (0, 1) (default 0.95)")
    f.add_argument("--confidence", type=float, default=0.95, help="confidence of the lower bound, in (0.5, 1) "
                   "(default 0.95)")
    f.add_argument("--near-goal", type=float, default=0.05, help="catch must bring the ball within this many "
                   "metres of the goal, in (0, 1] (default 0.05)")
    f.add_argument("--bootstrap", type=int, default=100, help="resamples for the K intervals, 10-100000 "
                   "(default 100)")
    f.add_argument("--seed", type=int, default=0, help="seed of the bootstrap resampling, >= 0 (default 0)")
    f.add_argument("--allow-broken-chain", action="store_true", help="write thresholds even when they break the "
                   "prepares chain (refused by default; exit status 1)")
    json_flag(f)
    quiet_flag(f)


__all__ = ["add_fit", "cmd_fit"]
