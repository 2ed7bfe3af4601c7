"""Evaluate every shipped agent and baseline on every leaderboard variant and resource task; rebuild the leaderboard.

Usage: ``python scripts/make_results.py [--overwrite | --overwrite-stale | --check] [--only SUBSTRING] [--protocol core]
[--out docs/leaderboard.md --figure docs/figures/leaderboard.png [--overwrite-page]]``.
Writes ``results/<env>_<variant>_<agent>_<protocol>.json`` with the full protocol (the evaluator of
``scripts/evaluate.py``), and ``results/<task>_<agent>_resource.json`` for the registry's resource agents on every
resource task (the ``resource`` protocol, ``docs/protocol.md``), for every entry that has no file yet and, when
``--out`` names a page, rebuilds
the leaderboard there (an existing page and figure are replaced only with ``--overwrite-page``). No
existing results file is replaced without being asked. A current one (valid, made with the agent's
metadata and the variant's description of now) is kept, so the driver can be rerun to fill in agents
that became available. A stale one (a retrained agent, a new learned model), an invalid one (e.g. an
older schema version) or an unreadable one (not JSON: the parse error) is kept too and listed with the
reason; the run then ends with a one-line error (exit status 2) and the leaderboard is not rebuilt.
``--overwrite-stale`` re-evaluates exactly those, each at the sizes its file recorded (so an entry
deliberately run reduced, a slow agent at fewer repetitions marked "(reduced)" on the leaderboard, stays
so); ``--overwrite`` re-evaluates every entry with the full protocol. An agent that ``baselines`` cannot
provide for a variant (not trained yet, or not applicable, e.g. Fisher-greedy without a Fisher
information) is listed as unavailable with the reason, and skipped. Every file is written atomically (a
failed write leaves the old file). The work is done by ``interferometer_gym.analysis.leaderboard.make_results``
and ``build``. ``--check`` evaluates and writes nothing: it lists every entry that is not current (stale, invalid,
unreadable or missing) and exits with status 2 if there is one.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from baselines.catalog import PROBE, RESOURCE, agent_names, cli_name
from baselines.registry import resolve_agent, resolve_resource_agent
from interferometer_gym.analysis.cli import run_command
from interferometer_gym.analysis.leaderboard import build, check_page_paths, make_results
from interferometer_gym.evaluation import PROTOCOLS


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default="core", choices=sorted(PROTOCOLS))
    probe, resource = ([cli_name(name) for name in agent_names(serves=tier)] for tier in (PROBE, RESOURCE))
    registered = list(dict.fromkeys(probe + resource))
    parser.add_argument("--agents", nargs="+", default=registered, choices=registered, metavar="AGENT",
                        help=f"the agents to evaluate (default: every registered agent: {', '.join(probe)} on the "
                             f"variants, {', '.join(resource)} on the resource tasks)")
    parser.add_argument("--only", default=None, help="run only entries whose results file name contains this")
    replace = parser.add_mutually_exclusive_group()
    replace.add_argument("--overwrite", action="store_true",
                         help="re-run every entry whose results file exists, with the full protocol")
    replace.add_argument("--overwrite-stale", action="store_true",
                         help="re-run only the entries whose file is stale, invalid or unreadable, at the sizes "
                              "each recorded")
    replace.add_argument("--check", action="store_true",
                         help="evaluate nothing: list the entries that are stale, invalid, unreadable or missing "
                              "(exit status 2 if any)")
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--out", type=Path, default=None, help="rebuild the leaderboard page here (default: not)")
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/leaderboard.png"),
                        help="the leaderboard figure, with --out")
    parser.add_argument("--overwrite-page", action="store_true", help="replace an existing --out page and figure")
    args = parser.parse_args(argv)
    if args.check and args.out is not None:
        raise ValueError("--check writes nothing; it does not go with --out")
    if args.out is not None:  # fail before hours of evaluation, not after
        check_page_paths(args.out, args.figure, args.overwrite_page)

    written, unavailable, refused = make_results(
        resolve_agent, args.results, args.protocol, args.only, overwrite=args.overwrite,
        overwrite_stale=args.overwrite_stale, agents=[name for name in args.agents if name in probe],
        resource_factory=resolve_resource_agent, resource_agents=[name for name in args.agents if name in resource],
        check_only=args.check)
    if args.check:
        print(f"{len(refused)} entries not current; {len(unavailable)} unavailable")
        for entry in refused:
            print(f"  {entry}")
        if refused:
            raise FileExistsError(f"{len(refused)} results file(s) stale, invalid, unreadable or missing (listed "
                                  "above); scripts/make_results.py --overwrite-stale re-evaluates them")
        return
    if refused:
        print("leaderboard page not rebuilt: results files were not replaced (below)")
    elif args.out is not None:
        _, figure = build(args.results, args.out, args.figure, overwrite=args.overwrite_page)
        print(f"wrote {args.out}" + (f" and {figure}" if figure else ""))
    else:
        print("leaderboard page not rebuilt (no --out); run scripts/leaderboard.py --overwrite")
    print(f"{len(written)} results written; {len(unavailable)} unavailable:")
    for line in unavailable:
        print("  " + line)
    if refused:
        print(f"{len(refused)} results files not replaced:")
        for entry in refused:
            print(f"  {entry}")
        raise FileExistsError(f"{len(refused)} results file(s) stale, invalid or unreadable were kept (listed "
                              "above); pass --overwrite-stale to re-evaluate them at their recorded sizes, or "
                              "--overwrite to re-run every entry with the full protocol")


if __name__ == "__main__":
    sys.exit(run_command(main))
