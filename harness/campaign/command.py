"""``viper campaign SPEC [--backend local|ray|inline] [--workers N] [--address ADDR] [--out DIR]``
and ``viper campaign report DIR``: the study hook (:func:`add_subcommand`) of the registry.

A spec is a shipped name (``viper campaign --help`` lists them; ``harness/campaigns/``) or
a path to a ``.toml`` file. The campaign ends with its counts and the report, and exits 0 when
every run was flown (criteria failing is a result, not an error), 1 when some could not be
(their rows say why; a rerun retries them and skips the rest), 130 on Ctrl-C (what finished
is kept).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_FAILED_RUNS = 1
EXIT_INTERRUPTED = 130


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}; allowed: an integer >= 1")
    return n


def add_backend_options(p: argparse.ArgumentParser, default: str = "local",
                        note: str = "") -> None:
    """``--backend`` and ``--workers``, as every command that flies through the campaign
    runner takes them (``note``: what the help adds, e.g. which subcommand uses them)."""
    lead = f"{note}: " if note else ""
    p.add_argument("--backend", choices=("local", "ray", "inline"), default=default,
                   help=f"{lead}where the runs fly (default {default}): local, a process pool; "
                   "ray, Ray tasks; inline, this process, one run after another (the cleanest "
                   "compute timings); runs already in --out are not flown again")
    p.add_argument("--workers", type=_workers, default=None,
                   help=f"{lead}parallel runs (default: one per CPU; ray: the cluster's CPUs)")


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """``viper campaign ...`` (appended to the command line by harness.cli's study hook)."""
    from harness.campaign.spec import available

    p = sub.add_parser(
        "campaign", help="fly many runs from a spec (grids, seeded draws) on a local pool or "
        "a Ray cluster, resumable; `campaign report DIR` summarises one",
        description="Fly a campaign spec, or (`viper campaign report DIR`) report on one. "
        "Shipped specs: " + ", ".join(available()) + ".")
    p.add_argument("spec", metavar="SPEC|report",
                   help="a shipped spec name or a .toml path; or the word `report`")
    p.add_argument("dir", nargs="?", type=Path, metavar="DIR",
                   help="with `report`: the campaign's folder (its --out)")
    add_backend_options(p)
    p.add_argument("--address", default=None,
                   help="ray: join this cluster (HOST:PORT or auto) instead of starting one")
    p.add_argument("--out", type=Path, default=None,
                   help="the campaign's folder (default logs/campaigns/<spec name>)")
    p.add_argument("--no-plots", action="store_true", help="report without plots")
    p.set_defaults(func=cmd_campaign)


def cmd_campaign(a: argparse.Namespace) -> int:
    from harness.campaign.report import report

    if a.spec == "report":
        if a.dir is None:
            raise ValueError("report needs the campaign's folder: viper campaign report DIR")
        given = [o for o, v in (("--out", a.out), ("--workers", a.workers),
                                ("--address", a.address)) if v is not None]
        if given:
            raise ValueError(f"{given[0]} is for flying a campaign, not for report")
        report(a.dir, draw=not a.no_plots, title=f"campaign {a.dir}: ")
        return 0
    if a.dir is not None:
        raise ValueError(f"unexpected argument {str(a.dir)!r}; a folder goes with `report` "
                         "(viper campaign report DIR), a campaign's output with --out DIR")
    from harness.campaign.runner import run_campaign
    from harness.campaign.spec import load

    spec = load(a.spec)
    n = len(spec.runs) * spec.repeats
    out = a.out or Path("logs/campaigns") / spec.name
    print(f"campaign {spec.name}: {n} runs{f' ({spec.description})' if spec.description else ''}"
          f"; backend {a.backend}; results in {out}", flush=True)
    try:
        res = run_campaign(spec, backend=a.backend, workers=a.workers, address=a.address,
                           out=out)
    except KeyboardInterrupt:
        print(f"interrupted: the finished runs are kept in {out}; rerun the same command to "
              "fly the rest", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(res.summary())
    report(res.out, draw=not a.no_plots)
    return EXIT_FAILED_RUNS if res.failed else 0
