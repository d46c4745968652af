"""The adaptive-probing and follow-up options shared by ``palpate simulate`` and ``palpate deploy``.

``--adaptive [--budget N] [--tolerance MM] [--seed-grid LxP]`` set ``survey.adaptive`` of the
scenario (docs/adaptive.md): a seed grid over the region, then each next probe placed online by
:class:`palpate.systems.adaptive.AdaptivePlanner` on the contacts so far, until the budget or the
tolerance. Frames W, metres (the tolerance is given in millimetres on the command line).
``--follow-up N`` sets ``survey.follow_up`` (issue 33, docs/survey.md "Follow-ups"): at most N
probes after the grid where the survey is unsure (0, the default: none; -1: 40 % of the grid's).
"""

from __future__ import annotations

import argparse
import math

from palpate.errors import input_error


def add_adaptive_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--adaptive``, ``--budget``, ``--tolerance`` and ``--seed-grid`` to ``parser``."""
    parser.add_argument("--adaptive", action="store_true",
                        help="place the probes online where the estimate is least sure of the "
                             "relief (docs/adaptive.md), instead of the grid")
    parser.add_argument("--budget", type=int, default=None, metavar="N",
                        help="adaptive: most probes, seeds included (default: scenario's, 14)")
    parser.add_argument("--tolerance", type=float, default=None, metavar="MM",
                        help="adaptive: stop when the predicted RMS error is at most this [mm] "
                             "(default: scenario's, 0 = run to the budget)")
    parser.add_argument("--seed-grid", default=None, metavar="LxP",
                        help="adaptive: the seed grid, lines x points (default: scenario's, 2x2)")


def apply_adaptive_options(args: argparse.Namespace, scenario) -> None:
    """Apply the options to ``scenario.survey.adaptive`` (raises InputError naming the option);
    ``--budget``/``--tolerance``/``--seed-grid`` need ``--adaptive`` (or the scenario's
    ``survey.adaptive.enabled``), and ``--grid`` excludes adaptive probing."""
    # Command boundary: the parsers import this module for --help (survey_plan loads numpy).
    from palpate.systems.survey_plan import parse_grid

    a = scenario.survey.adaptive
    if getattr(args, "adaptive", False):
        a.enabled = True
    for name in ("budget", "tolerance", "seed_grid"):
        if getattr(args, name, None) is not None and not a.enabled:
            flag = "--" + name.replace("_", "-")
            raise input_error(f"{flag} is given without --adaptive", where=flag,
                              fix=f"add --adaptive, or drop {flag}")
    if not a.enabled:
        return
    if getattr(args, "grid", None) is not None:
        raise input_error("--grid and adaptive probing exclude each other", where="--grid",
                          fix="drop --grid (the adaptive survey's seed grid is --seed-grid)")
    if args.budget is not None:
        if args.budget < 1 or args.budget > 10000:
            raise input_error(f"--budget is {args.budget}", where="--budget",
                              fix="give 1 to 10000 probes")
        a.budget = int(args.budget)
    if args.tolerance is not None:
        if not (math.isfinite(args.tolerance) and args.tolerance >= 0):
            raise input_error(f"--tolerance is {args.tolerance}", where="--tolerance",
                              fix="give the predicted RMS error to stop at in millimetres, "
                                  ">= 0 (0: run to the budget)")
        a.tolerance_m = float(args.tolerance) * 1e-3
    if args.seed_grid is not None:
        lines, points = parse_grid(args.seed_grid, where="--seed-grid", minimum=1)
        a.seed_grid = [lines, points]
    lines, points = a.seed_grid
    if lines * points > a.budget:
        raise input_error(f"the seed grid {lines}x{points} has more probes than the budget "
                          f"{a.budget}", where="--seed-grid" if args.seed_grid else "--budget",
                          fix="raise --budget or take a smaller --seed-grid")


def add_follow_up_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--follow-up N`` to ``parser``."""
    parser.add_argument("--follow-up", type=int, default=None, metavar="N",
                        help="at most N follow-up probes where the survey is unsure (a contact "
                             "that is not ok, neighbours that disagree), shifted or pitched to "
                             "feel what one press could not (docs/survey.md); 0: none "
                             "(default: scenario's, 0; -1: 40 %% of the grid's probes)")


def apply_follow_up_option(args: argparse.Namespace, scenario) -> None:
    """Apply ``--follow-up`` to ``scenario.survey.follow_up`` (InputError naming it)."""
    n = getattr(args, "follow_up", None)
    if n is None:
        return
    if n < -1 or n > 10000:
        raise input_error(f"--follow-up is {n}", where="--follow-up",
                          fix="give 0 (no follow-ups) to 10000 probes, or -1 for 40 % of the "
                              "grid's probes")
    scenario.survey.follow_up = int(n)
