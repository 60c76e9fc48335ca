"""Per-behaviour domain fits of a deployment from probe runs, and their true success on
fresh probes (issue 14 item 3; pipeline.domainfit).

    python benchmarks/bench_domainfit.py --deployment fixtures/deployment_default.json \
        --probes 1500 --seed 1 --target 0.9 [--config fixtures/workspace_beam.toml] [--out FITTED.json]

For every behaviour whose domain is bounded (eta alone, or eta, phi and kappa): ``--probes``
probe episodes from ``default_rng([seed, i])`` (every one counted: evidence, or started
unsafe, lost during the lock-on, never ran, started in its target), the fitted box with its
evidence (inside, shell, lower bounds; above the goals handed to it, pipeline.domainfit.chain_floor),
then as many fresh probes (seed + 1000) and the true success of those whose first
invocation lies inside the fitted box (95 % Wilson interval) against the target. Place and
toss are probed from the composite's own handovers (pipeline.domainfit.HANDOVER_LAWS; a
throw that never reaches the behaviour is counted as never handed over); place is probed
after the toss, in the deployment with the toss's fitted domain (pipeline.domainfit.fitted_first). ``--out``
writes the deployment with the fitted domains (evidence in the file). Behaviours with an
unbounded domain are not fitted. The cup task:

    python benchmarks/bench_domainfit.py --deployment fixtures/deployment_cup.json \
        --config fixtures/workspace_cup.toml --probes 1500 --seed 1 --target 0.9

``--handover all`` (or a list of behaviour names) probes those behaviours from the
composite's handovers too, and ``--centre X Y --radius R`` draws the composite's throws in
that disc, throw i exactly as benchmarks/bench_workspace.py draws it (the beam's far side:
``--centre 0.6 0.42 --radius 0.06``). ``--workers`` runs that many probe jobs at once (a
behaviour's probes and its fresh probes are two); ``--behaviour NAME ...`` fits only those (the others keep their domains in ``--out``). The
containing bat, probed from its invocations across the episode and paired with the chain
from the same hand-overs, fitted where it meets the target and beats the chain
(pipeline.containfit: the box searched on half of the probes and certified on the other
half, which the search never sees; a box that fails its certification is reported and
never written, ``--out`` then exits 1; so does a containing behaviour with no box at all,
and a run in which no behaviour got a box: its hand-set domain is not a fit), in the
containment figure's rig. A behaviour of another kind with no box keeps the file's own
domain in ``--out``, and the file's note names it:

    python benchmarks/bench_domainfit.py --deployment fixtures/deployment_contain.json \
        --config fixtures/sim_contain.toml --behaviour contain --probes 1500 --seed 1 \
        --out fitted.json

A containing behaviour's refusal is printed with its figures (pipeline.containfit.Refusal:
the stage, the failing paired tests of the boxes shown, their counts and bounds); ``--json
FILE`` writes every behaviour's result, fit or refusal, whether or not ``--out`` is
written; ``--edge beats`` fits a containing behaviour by the session-10 edge rule.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from ingest.atomic import write_text  # noqa: E402
from ingest.deployment import read_deployment  # noqa: E402
from ingest.probefile import ProbeFileError, load_probes, save_probes  # noqa: E402
from ingest.strictjson import dumps as strict_dumps  # noqa: E402
from pipeline.composition import Box  # noqa: E402
from pipeline.containfit import DEFAULT_EDGE, EDGE_RULES, ContainFit, NoContainBox, Refusal, UncertifiedFit  # noqa: E402
from pipeline.deployment import dump_deployment  # noqa: E402
from pipeline.domainfit import (chain_floor, check_domain, domain_shape, fit_behaviour, fitted_first,  # noqa: E402
                                probe_behaviour)
from pipeline.errors import DppError  # noqa: E402
from pipeline.fit import FitConfig  # noqa: E402
from pipeline.params import SimConfig, config_from_toml  # noqa: E402


def _bounds(box: Box) -> str:
    return ", ".join(f"{key} < {v:.4g}" for key, v in zip(("eta_jpkg", "phi_m", "kappa_mps"), box.upper())
                     if v != float("inf"))


def _digest(path: str | None) -> str | None:
    """sha256 of a file's bytes (None for no file): a probe file records its deployment's and
    config's, and --load-probes refuses other contents under the same names."""
    if path is None:
        return None
    import hashlib
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def _code_version() -> str:
    """The repository's commit (and '+changes' when its tracked files differ), for a probe file's meta."""
    import subprocess
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        head = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", here, "diff", "--quiet", "HEAD", "--", "pipeline"]).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes in pipeline/" if dirty else "")


def _refusal_lines(name: str, r: Refusal) -> list[str]:
    """A containing behaviour's refusal (pipeline.containfit.Refusal) as indented lines: the
    stage, the box counts, each candidate box and its paired tests, the held-out figures."""
    out = [f"{name}: refused at [{r.stage}]: search part {r.search_probes} probes, {r.certify_probes} held out"
           + ("" if r.stage == "certification" else
              f"; {r.boxes} candidate boxes, {r.reach_target} reach the target, {r.passing} pass every paired test")]
    if r.reach_target:
        out.append(f"{name}:   of the {r.reach_target} reaching the target, failing each paired test: "
                   + ", ".join(f"{reg} {n}" for reg, n in r.failing))
    for c in r.candidates:
        out.append(f"{name}:   {c.why} ({_bounds(Box(*c.bounds.values()))}): inside {c.successes}/{c.n}, lower "
                   f"bound {c.lcb:.3f} ({'reaches' if c.target_ok else 'misses'} the target), the chain "
                   f"{c.chain_successes}/{c.n}")
        out.extend(f"{name}:     {t.describe()}" for t in c.tests)
    if r.certification:
        out.append(f"{name}:   held out:")
        out.extend(f"{name}:     {t.describe()}" for t in r.certification)
    return out


def _probe(job, fresh: bool):
    """The probes of one behaviour, or (``fresh``) its fresh probes (seed + 1000)."""
    spec, name, cfg, n, seed, handover, throws = job
    return probe_behaviour(spec, name, cfg, n, seed + 1000 * fresh, handover, throws)


def _probe_twice(job):
    """The probes of one behaviour and its fresh probes."""
    return _probe(job, False), _probe(job, True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--deployment", default="fixtures/deployment_default.json")
    p.add_argument("--config", help="simulator TOML (workspace); frames are off here")
    p.add_argument("--probes", type=int, default=1500)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--target", type=float, default=0.9)
    p.add_argument("--out", help="write the deployment with the fitted domains here")
    p.add_argument("--handover", nargs="+", default=[],
                   help="behaviours (or 'all') probed from the composite's handovers as place and toss are")
    p.add_argument("--centre", type=float, nargs=2, default=None,
                   help="the composite's throw centre x y [m] for handover probes (default: the goal)")
    p.add_argument("--radius", type=float, default=None, help="its throw disc radius [m] (default: the config's)")
    p.add_argument("--workers", type=int, default=1, help="processes probing at once (a behaviour's probes and its "
                   "fresh probes are two jobs)")
    p.add_argument("--behaviour", nargs="+", default=[], help="fit only these behaviours (default: every one)")
    p.add_argument("--edge", choices=EDGE_RULES, default=None,
                   help="a containing behaviour's edge rule (pipeline.containfit.EDGE_RULES; default: "
                   "containfit.DEFAULT_EDGE)")
    p.add_argument("--save-probes", metavar="FILE", help="write the probes and fresh probes drawn here "
                   "(ingest.probefile, .npz) for a later --load-probes")
    p.add_argument("--load-probes", metavar="FILE", help="fit from the probes --save-probes wrote (with the same "
                   "--deployment, --config, --probes, --seed, --behaviour, --handover, --centre, --radius) "
                   "instead of simulating them")
    p.add_argument("--probes-only", action="store_true", help="simulate and save (--save-probes) only: no fit, "
                   "and nothing of the probes' outcomes printed")
    p.add_argument("--json", help="write every behaviour's result here (its fitted box and evidence, or why it "
                   "has none: a containing behaviour's refusal with its figures), whether or not --out is written")
    args = p.parse_args(argv)
    cfg = config_from_toml(open(args.config, encoding="utf-8").read(), args.config) if args.config else SimConfig()
    cfg = dataclasses.replace(cfg, frames=False)
    spec = read_deployment(args.deployment).spec
    fcfg = FitConfig(target=args.target)
    names = set(spec.names()) if args.handover == ["all"] else set(args.handover)
    if names - set(spec.names()):
        print(f"--handover: no behaviour {sorted(names - set(spec.names()))} in {args.deployment}; expected some of "
              f"{list(spec.names())} or 'all'", file=sys.stderr)
        return 2
    if set(args.behaviour) - set(spec.names()):
        print(f"--behaviour: no behaviour {sorted(set(args.behaviour) - set(spec.names()))} in {args.deployment}; "
              f"expected some of {list(spec.names())}", file=sys.stderr)
        return 2
    throws = None
    if args.centre is not None or args.radius is not None:
        centre = tuple(args.centre) if args.centre else (cfg.deployment.goal_x_m, cfg.deployment.goal_y_m)
        throws = (*centre, cfg.throw.radius_m if args.radius is None else args.radius)
    chosen = [b for b in spec.behaviours if not args.behaviour or b.name in args.behaviour]
    bounded = [b for b in chosen if domain_shape(spec, b.name)]
    after = fitted_first(spec, cfg, {b.name for b in bounded})  # place after the toss, with its fitted box
    specs = {}  # the deployment each behaviour is probed in

    def job(b, sp):
        specs[b.name] = sp
        return (sp, b.name, cfg, args.probes, args.seed, True if b.name in names else None, throws)

    def handed(name, runs):
        """The deployment with the fitted domain of ``name``'s handover (fitted_first)."""
        to = after[name]
        try:
            box, _fit = fit_behaviour(runs[to][0], domain_shape(spec, to), fcfg, chain_floor(spec, to, cfg))
        except DppError as exc:
            print(f"{name}: probed with {to}'s own domain, {to} has no fit: {exc}")
            return spec
        return spec.with_domains({to: box})

    first = [b for b in bounded if b.name not in after]
    then = [b for b in bounded if b.name in after]
    meta = {"deployment": args.deployment, "config": args.config, "probes": args.probes, "seed": args.seed,
            "behaviours": [b.name for b in bounded], "handover": sorted(names), "throws": throws}
    if args.probes_only and (not args.save_probes or then):
        print("--probes-only: needs --save-probes, and no behaviour probed after another's fit "
              f"({', '.join(b.name for b in then)})" if then else "--probes-only: needs --save-probes",
              file=sys.stderr)
        return 2
    digests = {"deployment_sha256": _digest(args.deployment), "config_sha256": _digest(args.config)}
    if args.load_probes:
        try:
            runs, saved = load_probes(args.load_probes)
        except ProbeFileError as exc:
            print(f"--load-probes: {exc}", file=sys.stderr)
            return 2
        if {k: v for k, v in saved.items() if k in meta} != json.loads(json.dumps(meta)) or set(meta) - set(saved):
            print(f"--load-probes: {args.load_probes} holds the probes of {saved}, not of these arguments {meta}",
                  file=sys.stderr)
            return 2
        changed = [k.split("_")[0] for k, v in digests.items() if k in saved and saved[k] != v]
        if changed:
            print(f"--load-probes: the {' and '.join(changed)} file's content differs from the one the probes of "
                  f"{args.load_probes} were drawn with", file=sys.stderr)
            return 2
        unchecked = [k.split("_")[0] for k in digests if k not in saved]
        print(f"probes loaded from {args.load_probes} (drawn by {saved.get('code', 'an unnamed tree')})"
              + (f"; the file records no digest of the {' and '.join(unchecked)}: their content is not checked"
                 if unchecked else ""))
        for b in first:
            specs[b.name] = spec
        for b in then:
            specs[b.name] = handed(b.name, runs)
    elif args.workers > 1:
        with ProcessPoolExecutor(args.workers) as ex:  # probes and fresh probes of each behaviour at once
            def both(j):
                return ex.submit(_probe, j, False), ex.submit(_probe, j, True)
            futs = {b.name: both(job(b, spec)) for b in first}
            for b in then:
                to = after[b.name]
                futs[b.name] = both(job(b, handed(b.name, {to: tuple(f.result() for f in futs[to])})))
            runs = {name: tuple(f.result() for f in fs) for name, fs in futs.items()}
    else:
        runs = {b.name: _probe_twice(job(b, spec)) for b in first}
        runs.update({b.name: _probe_twice(job(b, handed(b.name, runs))) for b in then})
    if args.save_probes and not args.load_probes:
        save_probes(args.save_probes, runs, dict(meta, code=_code_version(), **digests))
        print(f"probes and fresh probes of {', '.join(runs)} saved to {args.save_probes}")
    if args.probes_only:
        return 0
    fitted, evidence, met, uncertified, unfitted = {}, {}, True, [], []
    results = {}  # --json: per behaviour
    refused = {}  # a containing behaviour's refusal, for --out's note
    for b in chosen:
        shape = domain_shape(spec, b.name)
        if not shape:
            print(f"{b.name}: unbounded domain, not fitted")
            results[b.name] = {"status": "unbounded"}
            continue
        probes, fresh = runs[b.name]
        if specs[b.name] is not spec:
            print(f"{b.name}: probed in the deployment with {after[b.name]}'s fitted domain "
                  f"({_bounds(next(x for x in specs[b.name].behaviours if x.name == after[b.name]).domain)})")
        drawn = (f"probes {probes.n_drawn}: {len(probes.success)} evidence, {probes.n_unsafe} unsafe starts not run, "
                 f"{probes.n_lockon_lost} lost in the lock-on, {probes.n_never_ran} never ran, "
                 f"{probes.n_in_target} started in the target, {probes.n_not_handed} never handed over")
        k, n, (lo, hi) = check_domain(fresh, Box(*b.domain.upper()))
        print(f"{b.name}: the deployment's own domain ({_bounds(Box(*b.domain.upper()))}): fresh probes inside "
              f"{k}/{n} = {100 * k / max(n, 1):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]")
        res = results[b.name] = {"drawn": probes.n_drawn, "evidence": len(probes.success),
                                 "own_domain": {"bounds": dict(zip(shape, (b.domain.upper()[i] for i in range(3)
                                                                           if math.isfinite(b.domain.upper()[i])))),
                                                "fresh_inside": n, "fresh_successes": k}}
        try:
            box, fit = fit_behaviour(probes, shape, fcfg, chain_floor(spec, b.name, cfg), args.edge)
        except UncertifiedFit as exc:  # the search's box, refused by its held-out probes: reported, never written
            k, n, (lo, hi) = check_domain(fresh, Box(*(exc.fit.bounds[x] for x in shape)))
            print(f"{b.name}: NOT certified ({drawn}): {exc.reason}; fresh probes inside that box: {k}/{n} = "
                  f"{100 * k / max(n, 1):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]")
            if exc.refusal is not None:
                print("\n".join(_refusal_lines(b.name, exc.refusal)))
                refused[b.name] = exc.refusal
            res.update(status="not certified", message=exc.reason, bounds=dict(exc.fit.bounds),
                       fresh_inside=n, fresh_successes=k,
                       refusal=None if exc.refusal is None else dataclasses.asdict(exc.refusal))
            uncertified.append(b.name)
            met = False
            continue
        except DppError as exc:
            if isinstance(exc, NoContainBox):
                print(f"{b.name}: no fit ({drawn}): {exc.reason}")
                print("\n".join(_refusal_lines(b.name, exc.refusal)))
                refused[b.name] = exc.refusal
                res.update(status="no fit", message=exc.reason, refusal=dataclasses.asdict(exc.refusal))
            else:
                print(f"{b.name}: no fit ({drawn}): {exc}")
                res.update(status="no fit", message=str(exc))
            unfitted.append(b.name)
            met = False
            continue
        k, n, (lo, hi) = check_domain(fresh, box)
        ok = n > 0 and k / n >= args.target
        met &= ok
        print(f"{b.name}: fitted {_bounds(box)}; {drawn}; inside "
              f"{fit.successes}/{fit.n} (lower bound {fit.lcb:.3f}), shell {fit.successes_shell}/{fit.n_shell} "
              f"(lower bound {fit.lcb_shell:.3f}); fresh probes inside: {k}/{n} = {100 * k / max(n, 1):.1f} % "
              f"[{100 * lo:.1f}, {100 * hi:.1f}] {'>=' if ok else '<'} target {args.target}")
        if isinstance(fit, ContainFit):
            kc, nc, _ = check_domain(dataclasses.replace(fresh, success=fresh.chain_success), box)
            print(f"{b.name}: paired with the chain (pipeline.containfit), certified: the inside figure above is "
                  f"the {fit.n_certify_probes} held-out probes' (the chain there {fit.chain_successes}/{fit.n}, "
                  f"pairs only the bat / only the chain won {fit.wins}/{fit.losses}); the search's own figures on "
                  f"its {fit.n_search_probes} probes (optimistic: the box was chosen on them): inside "
                  f"{fit.search_successes}/{fit.search_n} (lower bound {fit.search_lcb:.3f}), the chain "
                  f"{fit.search_chain_successes}; pairs only the bat / only the chain won: shell "
                  f"{fit.wins_shell}/{fit.losses_shell}, weakest face ({fit.weakest_face}) "
                  f"{fit.wins_face}/{fit.losses_face}; fresh probes inside, the chain from the same starts: "
                  f"{kc}/{nc} = {100 * kc / max(nc, 1):.1f} %")
            print(f"{b.name}:   the chosen box's paired tests on the search part:")
            print("\n".join(f"{b.name}:     {t.describe()}" for t in fit.search_tests))
            print(f"{b.name}:   held out:")
            print("\n".join(f"{b.name}:     {t.describe()}" for t in fit.certify_tests))
        fitted[b.name] = box
        evidence[b.name] = {"n": fit.n, "successes": fit.successes, "lcb": fit.lcb, "n_shell": fit.n_shell,
                            "successes_shell": fit.successes_shell, "lcb_shell": fit.lcb_shell,
                            "drawn": probes.n_drawn, "unsafe": probes.n_unsafe, "lockon_lost": probes.n_lockon_lost,
                            "never_ran": probes.n_never_ran, "in_target": probes.n_in_target,
                            "not_handed": probes.n_not_handed,
                            "fresh_inside": n, "fresh_successes": k}
        if isinstance(fit, ContainFit):
            evidence[b.name].update({"rule": "pipeline.containfit (paired with the chain; n, successes, lcb "
                                     "and chain_successes, wins, losses on the held-out probes, the rest on the "
                                     "search's)", "certified": fit.certified,
                                     "edge_rule": fit.edge, "search_probes": fit.n_search_probes, "certify_probes": fit.n_certify_probes,
                                     "search_n": fit.search_n, "search_successes": fit.search_successes,
                                     "search_lcb": fit.search_lcb, "wins": fit.wins, "losses": fit.losses,
                                     "chain_successes": fit.chain_successes, "wins_shell": fit.wins_shell,
                                     "losses_shell": fit.losses_shell, "weakest_face": fit.weakest_face,
                                     "wins_face": fit.wins_face, "losses_face": fit.losses_face,
                                     "fresh_chain_successes": kc,
                                     "search_tests": [dataclasses.asdict(t) for t in fit.search_tests],
                                     "certify_tests": [dataclasses.asdict(t) for t in fit.certify_tests]})
        res.update(status="fitted", bounds=dict(zip(shape, (box.upper()[i] for i in range(3)
                                                             if math.isfinite(box.upper()[i])))),
                   met=ok, fit=evidence[b.name])
    if args.json:
        write_text(args.json, strict_dumps({"deployment": args.deployment, "config": args.config,
                                            "probes": args.probes, "seed": args.seed, "target": args.target,
                                            "edge": args.edge or DEFAULT_EDGE, "loaded_from": args.load_probes,
                                            "met": met, "behaviours": results}, indent=1) + "\n")
    def failing(names):
        """The refusal's failing test, for --out's note."""
        words = []
        for nm in names:
            r = refused.get(nm)
            if r is None:
                continue
            tests = r.certification if r.stage == "certification" else (r.candidates[0].tests if r.candidates else ())
            bad = [t.region for t in tests if not t.passed]
            words.append(f"{nm} refused at [{r.stage}]" + (f", failing {', '.join(bad)}" if bad else ""))
        return f" ({'; '.join(words)})" if words else ""

    if args.out and uncertified:
        print(f"--out: not written: the box the search chose for {', '.join(uncertified)} failed its certification "
              f"on the held-out probes{failing(uncertified)} (pipeline.containfit); an uncertified box is never "
              f"written", file=sys.stderr)
        print("target NOT met for every behaviour")
        return 1
    unfit_contain = [b.name for b in chosen if b.name in unfitted and b.contain]
    if args.out and (unfit_contain or not fitted):
        why = (f"no box was certified for the containing {', '.join(unfit_contain)}{failing(unfit_contain)} (its "
               f"hand-set domain is not a fit, and a containing domain is written only certified)" if unfit_contain
               else "no behaviour got a fitted domain")
        print(f"--out: not written: {why}", file=sys.stderr)
        print("target NOT met for every behaviour")
        return 1
    if args.out:
        how = (f"; {', '.join(args.behaviour)} only" if args.behaviour else "") + \
            (f"; rig {args.config}" if args.config else "") + \
            (f"; probed from the composite's handovers: {', '.join(sorted(names))}" if names else "") + \
            (f"; its throws about ({throws[0]}, {throws[1]}) m, radius {throws[2]} m" if throws else "") + \
            "".join(f"; {b} probed with {to}'s fitted domain" for b, to in after.items() if specs[b] is not spec) + \
            (f"; NOT fitted (no box; the file's own domain kept): {', '.join(unfitted)}" if unfitted else "")
        note = (f"domains of {', '.join(fitted)} fitted by benchmarks/bench_domainfit.py from {args.deployment}: "
                f"{args.probes} probes per "
                f"behaviour, seed {args.seed}, target {args.target}{how}")
        write_text(args.out, dump_deployment(spec.with_domains(fitted), {"note": note, "evidence": evidence}))
    print("every fitted behaviour meets the target on fresh probes" if met else "target NOT met for every behaviour")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
