"""``microcmm campaign faults --runs 100 --out DIR``: the fault campaign (``diagrams/fault_campaign.py``).

Short sphere jobs through emulators backed by the simulated machine, each with one random
fault (mute, stall, corrupt or lost bytes, laser codes, probe stuck or spurious, emulator
killed, client killed); each run is checked (DONE or FAULT, the motors confirmed stopped or
the unconfirmed stages named, the points on disk equal to the points logged, ``--resume``
completes it) and the table of outcomes is printed and written to DIR/campaign.txt
(every run: DIR/campaign.json). Real time: about 20-40 s per run. Exit codes: 0 every run
passed every check, 1 some run did not (listed), 2 invalid input.
"""
from __future__ import annotations

import sys
from pathlib import Path

from diagrams.cli.common import UserError, int_arg


def register(sub) -> None:
    p = sub.add_parser("campaign", help="fault campaign: short jobs through the emulators, one random fault each",
                       description="Runs short measurement jobs through the sim-backed emulators, each with one "
                       "random fault, checks how each ends and that --resume completes it, and prints the table "
                       "of outcomes (diagrams/fault_campaign.py).")
    acts = p.add_subparsers(dest="campaign", metavar="CAMPAIGN")
    acts.required = True
    a = acts.add_parser("faults", help="random faults (kinds and times from the emulators' fault spec)")
    a.add_argument("--runs", type=int_arg(1, 10000), default=100, help="number of runs (default 100)")
    a.add_argument("--out", default="out/campaign", help="output directory (default out/campaign)")
    a.add_argument("--seed", type=int_arg(0, 2**31 - 1), default=1, help="random seed of the draw (default 1)")
    a.add_argument("--points", type=int_arg(1, 25), default=2, help="points per job (default 2)")
    a.add_argument("--kinds", nargs="+", default=None, metavar="KIND",
                   help="only these fault kinds, in turn (default: drawn from all)")
    a.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a scenario override for every job, e.g. --set job.approach_distance=1e-3 (repeatable)")
    a.add_argument("--quiet", action="store_true", help="no line per run")
    a.set_defaults(func=run_campaign_cmd)


def run_campaign_cmd(args) -> int:
    from diagrams import fault_campaign as FC

    if args.kinds:
        bad = [k for k in args.kinds if k not in FC.KINDS]
        if bad:
            raise UserError(f"--kinds {' '.join(bad)}: unknown (known: {', '.join(FC.KINDS)})")

    def progress(o):
        if not args.quiet:
            print(f"  run {o.index:3d}  {FC.FaultPlan(**o.fault).describe():60s}  {o.outcome:6s}  resume "
                  f"{o.resume if len(o.resume) < 40 else o.resume[:37] + '...'}  "
                  f"{'ok' if o.passed else 'FAILED A CHECK'}  ({o.wall_s:.0f} s)", file=sys.stderr, flush=True)

    if args.overrides:
        from diagrams.scenario import load_scenario

        load_scenario(None, list(args.overrides))  # a bad override is one line naming it, before any run
    outcomes = FC.run_campaign(args.runs, args.out, seed=args.seed, n_points=args.points, kinds=args.kinds,
                               progress=progress, overrides=args.overrides)
    print((Path(args.out) / "campaign.txt").read_text(), end="")
    return 0 if all(o.passed for o in outcomes) else 1
