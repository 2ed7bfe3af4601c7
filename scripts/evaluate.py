"""Evaluate an agent with the ``core`` or ``paper`` protocol and write a results JSON.

Examples::

    python scripts/evaluate.py --agent random                  # FourArm-v1, writes ./fourarmv1_..._random_core.json
    python scripts/evaluate.py --agent cem --update learned --out results/fourarmv1_learned_ideal_cem_core.json
    python scripts/evaluate.py --agent runs/cem/agent.npz --env MZ-v1 --phase-range full --protocol paper
    python scripts/evaluate.py --agent runs/my-ppo/model.zip   # saved with baselines.save_sb3 (model.json beside)
    python scripts/evaluate.py --agent my_package.agents:make_policy --name mine
    python scripts/evaluate.py --env MultiPassMZ-v0 --agent bayes-risk   # ./multipass_bayesrisk_resource.json
    python scripts/evaluate.py --env Ramsey-v0 --env-kwargs '{"T2": 10}' --agent cem   # its task ramsey-T2-10
    python scripts/evaluate.py --env MZTrack-v0 --agent cem               # ./mztrack_cem_tracking.json

``--agent`` is a simple agent built for the env by ``baselines.make_agent`` (random, zero,
fisher-greedy, ...), a shipped trained agent (cem, ppo; the names are the agent registry's,
``baselines.catalog``), a saved agent's path (``.npz``), a stable-baselines3
model (``.zip``, loaded by the SB3 class that saved it, or ``--sb3-class``) or ``module:callable`` (called
with no arguments, it returns an object with ``predict``); all are resolved by
``baselines.registry.resolve_agent``. An agent trained for another env or variant is refused; the
episodes run in the observation and action modes its metadata records (another mode given with
``--env-kwargs`` is refused); one whose metadata names another ``n_probes`` or another version of the env id is
evaluated with a warning. An SB3 model needs its metadata beside it (``model.json`` for ``model.zip``, written
by ``baselines.save_sb3``), or the modes it acts in given with ``--env-kwargs``: without either its modes are
unknown, and the env's defaults would score it wrongly without a word, so it is refused.
The results entry is named after the agent's run folder unless ``--name`` is given. The results file goes into
the current folder unless ``--out`` names another path (the leaderboard reads ``results/``: write there only on
purpose); a reduced protocol's file name ends in ``_reduced``, an own truth set's in ``_own<seed>``. The protocol
is documented in docs/protocol.md.

On a resource env (``MultiPassMZ-v0``, ``Ramsey-v0``) ``--agent`` is one of the registry's resource agents (built on
the evaluator's own vector env, whose posterior the belief-aware ones read), the shipped ``cem`` (of the env's
protocol task, else of its env id; the episodes run in its acting modes) or a saved resource policy (``.npz``); the
protocol is ``resource`` (``evaluate_resource``: the RMSE after the budget, ``RMSE x N / pi`` and the limits;
``--n-truths`` gives fewer episodes, a reduced run), and the file is named after the task the env is
(``<task>_<agent>_resource.json``), or after the env when it is none of the protocol's tasks. Flags of the
probe-count envs (``--update``, ``--device``, ``--phase-range``, ``--repetitions``, ``--n-probes``, ...) are refused.

On a tracking env (``MZTrack-v0``, ``FourArmTrack-v0``, whose truth drifts) ``--agent`` is resolved as on the
probe-count envs and the protocol is ``tracking`` (``evaluate_tracking``, as docs/tracking.md runs it: the
steady-state tracking MSE after the task's burn-in, against the posterior Cramer-Rao bound of the walk;
``--n-truths`` episodes, default ``TRACKING_EPISODES``). The file is the result's ``to_dict()`` (the entries of
docs/tracking.json), named ``<task>_<agent>_tracking.json``; ``--n-truths``, ``--n-probes`` or ``--env-kwargs``
make it ``_reduced``. ``--own-truths``, ``--repetitions`` and the Ray backend are refused there.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import interferometer_gym
from baselines.catalog import PROBE, RESOURCE, agent_names, cli_name
from baselines.registry import SB3_CLASSES, agent_label, env_tier, resolve_agent, resolve_resource_agent
from interferometer_gym.analysis.cli import (
    EVALUATION_SEED_ARG,
    NON_NEGATIVE_INT,
    POSITIVE_INT,
    default_results_path,
    parse_env_kwargs,
    results_table,
    run_command,
    variant_kwargs,
)
from interferometer_gym.distributed import BACKENDS
from interferometer_gym.evaluation import EVALUATION_SEED, PROTOCOLS, draw_truths, evaluate, save_results
from interferometer_gym.evaluation.resource import RESOURCE_PROTOCOLS, resource_config, resource_results, task_of
from interferometer_gym.evaluation.tracking import TRACKING_EPISODES, evaluate_tracking
from interferometer_gym.families import family_of_env
from interferometer_gym.files import check_output, write_text


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", required=True,
                        help=f"agent name ({', '.join(map(cli_name, agent_names(serves=PROBE)))}; on the resource "
                             f"envs: {', '.join(map(cli_name, agent_names(serves=RESOURCE)))}), a path (.npz, SB3 "
                             ".zip) or module:callable")
    parser.add_argument("--name", default=None,
                        help="agent name shown on the leaderboard (default: --agent, or its run folder for a path)")
    parser.add_argument("--sb3-class", default=None, choices=list(SB3_CLASSES),
                        help="SB3 algorithm of a .zip agent (default: detected from the model's data)")
    parser.add_argument("--sampled", action="store_true",
                        help="outside agents (.zip, module:callable): sampled actions (predict(deterministic=False))")
    parser.add_argument("--env", default="FourArm-v1",
                        choices=sorted([*interferometer_gym.VERSIONED_ENV_IDS, *interferometer_gym.RESOURCE_ENV_IDS,
                                        *interferometer_gym.TRACKING_ENV_IDS]),
                        help="env id (default: %(default)s; the -v1 ids are the recommended ones, -v0 the paper's; "
                             "MultiPassMZ-v0 and Ramsey-v0 are the resource envs, MZTrack-v0 and FourArmTrack-v0 "
                             "the tracking envs)")
    parser.add_argument("--update", default=None,
                        help="update variant (likelihood, the default, learned, frequency, ...)")
    parser.add_argument("--device", default=None, help="device name (ideal, the default, imperfect, ...)")
    parser.add_argument("--phase-range", default=None, choices=["half", "full"],
                        help="MZ only: 'full' [0, 2 pi) (the env default) or 'half' [0, pi]")
    parser.add_argument("--env-kwargs", default="{}", help='extra env kwargs as JSON, e.g. \'{"n_particles": 2000}\'')
    parser.add_argument("--protocol", default=None, choices=sorted([*PROTOCOLS, *RESOURCE_PROTOCOLS, TRACKING]),
                        help="core (the default) or paper; resource on a resource env, tracking on a tracking env "
                             "(their only ones)")
    parser.add_argument("--agent-seed", type=NON_NEGATIVE_INT, default=0, help="seed of a simple agent's own generator")
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED,
                        help=f"first evaluation seed (>= {EVALUATION_SEED})")
    parser.add_argument("--n-truths", type=POSITIVE_INT, default=None,
                        help="use only the first truths (quick check); with --own-truths, how many (default 100); "
                             "on a resource env, fewer episodes")
    parser.add_argument("--own-truths", type=NON_NEGATIVE_INT, default=None, metavar="SEED",
                        help="a truth set of your own choosing instead of the shipped one: truths uniform in the "
                             "core box (0.3 rad inside) drawn from this generator seed")
    parser.add_argument("--repetitions", type=POSITIVE_INT, default=None, help="fewer repetitions (quick check)")
    parser.add_argument("--n-probes", type=POSITIVE_INT, default=None, help="fewer probes (quick check)")
    parser.add_argument("--batch-size", type=POSITIVE_INT, default=None, help="episodes stepped together (500)")
    parser.add_argument("--out", default=None, help="results JSON (default: <env>_<variant>_<agent>_<protocol>.json "
                                                    "in the current folder; the leaderboard reads results/)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing results file")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="run the episodes here or on Ray (the same curves; docs/scaling-out.md)")
    parser.add_argument("--num-workers", type=POSITIVE_INT, default=None,
                        help="with --backend ray: tasks (default: one per CPU of the cluster)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser.parse_args(argv)


def default_out(args: argparse.Namespace, variant: dict, name: str, protocol: str) -> Path:
    """The results file in the current folder, named after env, variant, agent and protocol; a reduced protocol or
    an own truth set says so in the name (it is not the official file of that entry)."""
    path = default_results_path(args.env, variant, name, protocol, results_dir=".")
    if args.own_truths is not None:
        return path.with_name(f"{path.stem}_own{args.own_truths}.json")
    if any(value is not None for value in (args.n_truths, args.repetitions, args.n_probes)):
        return path.with_name(f"{path.stem}_reduced.json")
    return path


def check_writable(out: Path) -> None:
    """``OSError`` naming ``out`` when its folder (if it exists yet) refuses a new file: before the evaluation, not
    after it."""
    if out.parent.is_dir():
        try:
            tempfile.TemporaryFile(dir=out.parent).close()
        except OSError as err:
            raise OSError(f"cannot write {out}: {err.strerror or err}") from None


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if env_tier(args.env) == RESOURCE:
        evaluate_resource_env(args)
        return
    if args.env in interferometer_gym.TRACKING_ENV_IDS:
        evaluate_tracking_env(args)
        return
    protocol = args.protocol or "core"
    if protocol not in PROTOCOLS:
        raise ValueError(f"--protocol {protocol} is not the probe-count envs'; {args.env} takes {sorted(PROTOCOLS)}")
    variant = variant_kwargs(args.env, args.update or "likelihood", args.device or "ideal", args.phase_range)
    extra = parse_env_kwargs(args.env_kwargs, variant)
    name = args.name or agent_label(args.agent)
    out = check_output(args.out or default_out(args, variant, name, protocol), args.overwrite, create_parent=True)
    check_writable(out)
    n_probes = args.n_probes or PROTOCOLS[protocol]["n_probes"]
    agent = resolve_agent(args.agent, args.env, variant, extra, seed=args.agent_seed, sb3_class=args.sb3_class,
                          n_probes=n_probes, deterministic=not args.sampled)
    truths = None
    if args.own_truths is not None:
        family = family_of_env(args.env).at(variant.get("phase_range"))
        truths = draw_truths(family, args.n_truths or PROTOCOLS[protocol]["n_truths"], args.own_truths)
    results = evaluate(
        agent, args.env, {**variant, **extra}, protocol, agent_name=name, seed=args.seed,
        n_truths=args.n_truths, repetitions=args.repetitions, n_probes=args.n_probes, truths=truths,
        truths_seed=args.own_truths, batch_size=args.batch_size or 500, progress=not args.no_progress,
        backend=args.backend, num_workers=args.num_workers,
    )
    write(results, out, args.overwrite)


#: Flags of the probe-count envs, refused on a resource env (whose protocol fixes its episodes and batches).
PROBE_FLAGS = ("update", "device", "phase_range", "own_truths", "repetitions", "n_probes", "batch_size",
               "sb3_class", "num_workers")


def evaluate_resource_env(args: argparse.Namespace) -> None:
    """``--env MultiPassMZ-v0`` or ``Ramsey-v0``: the resource protocol (see the module docstring)."""
    given = [f"--{key.replace('_', '-')}" for key in PROBE_FLAGS if getattr(args, key) is not None]
    given += [flag for flag, on in (("--sampled", args.sampled), ("--backend", args.backend != "local")) if on]
    if given:
        raise ValueError(f"{', '.join(given)}: not for the resource env {args.env}, whose protocol "
                         f"{sorted(RESOURCE_PROTOCOLS)} fixes its episodes (truths from the prior; --n-truths gives "
                         "fewer) and batches; set its kwargs with --env-kwargs")
    protocol = args.protocol or "resource"
    if protocol not in RESOURCE_PROTOCOLS:
        raise ValueError(f"--protocol {protocol} is the probe-count envs'; {args.env} takes "
                         f"{sorted(RESOURCE_PROTOCOLS)}")
    factory, metadata, env_kwargs = resolve_resource_agent(args.agent, args.env, parse_env_kwargs(args.env_kwargs))
    name = args.name or agent_label(args.agent)
    path = default_results_path(task_of(resource_config(args.env, env_kwargs)) or args.env, {}, name, protocol, ".")
    default = path.with_name(f"{path.stem}_reduced.json") if args.n_truths is not None else path
    out = check_output(args.out or default, args.overwrite, create_parent=True)
    check_writable(out)
    results = resource_results(factory, args.env, env_kwargs, agent_name=name, agent_metadata=metadata,
                               protocol=protocol, n_episodes=args.n_truths, seed=args.seed, agent_seed=args.agent_seed)
    write(results, out, args.overwrite)


#: The tracking envs' only protocol, and the flags it refuses (its truths are drawn per episode, one repetition each).
TRACKING, TRACKING_REFUSED = "tracking", ("own_truths", "repetitions", "num_workers")


def evaluate_tracking_env(args: argparse.Namespace) -> None:
    """``--env MZTrack-v0`` or ``FourArmTrack-v0``: the tracking protocol (see the module docstring)."""
    given = [f"--{key.replace('_', '-')}" for key in TRACKING_REFUSED if getattr(args, key) is not None]
    given += ["--backend"] if args.backend != "local" else []
    if given:
        raise ValueError(f"{', '.join(given)}: not for the tracking env {args.env}, whose protocol draws each "
                         f"episode's truth (--n-truths gives the number of episodes) and runs here")
    if (args.protocol or TRACKING) != TRACKING:
        raise ValueError(f"--protocol {args.protocol} is not the tracking envs'; {args.env} takes ['{TRACKING}']")
    variant = variant_kwargs(args.env, args.update or "likelihood", args.device or "ideal", args.phase_range)
    extra = parse_env_kwargs(args.env_kwargs, variant)
    name = args.name or agent_label(args.agent)
    path = default_results_path(args.env, {}, name, TRACKING, ".")
    reduced = args.n_truths is not None or args.n_probes is not None or extra
    out = check_output(args.out or (path.with_name(f"{path.stem}_reduced.json") if reduced else path),
                       args.overwrite, create_parent=True)
    check_writable(out)
    agent = resolve_agent(args.agent, args.env, variant, extra, seed=args.agent_seed, sb3_class=args.sb3_class,
                          n_probes=args.n_probes, deterministic=not args.sampled)
    result = evaluate_tracking(agent, args.env, n_episodes=args.n_truths or TRACKING_EPISODES, seed=args.seed,
                               env_kwargs={**variant, **extra}, n_probes=args.n_probes,
                               batch_size=args.batch_size or 100, agent_name=name)
    try:
        write_text(out, json.dumps(result.to_dict(), indent=1, allow_nan=False) + "\n", args.overwrite,
                   create_parent=True)
    except OSError as err:
        raise OSError(f"cannot write {out}: {err.strerror or err}") from None
    ratio = "" if result.ratio is None else f"; over the PCRB steady state {result.ratio:.3f} ± {result.ratio_se:.3f}"
    print(f"{name} on {args.env} ({result.n_episodes} episodes x {result.n_probes} probes, burn-in {result.burn_in}): "
          f"steady-state tracking MSE {result.steady_mse:.4g} ± {result.steady_mse_se:.2g}{ratio}")
    print(f"wrote {out}")


def write(results: dict, out: Path, overwrite: bool) -> None:
    """Save ``results`` as ``out`` and print their table."""
    try:
        save_results(results, out, overwrite=overwrite)
    except OSError as err:  # name the file asked for, not the writer's temporary file beside it
        raise OSError(f"cannot write {out}: {err.strerror or err}") from None
    print(results_table(results))
    print(f"wrote {out}")


if __name__ == "__main__":
    sys.exit(run_command(main))
