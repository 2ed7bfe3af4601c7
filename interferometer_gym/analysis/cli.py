"""What the command lines share: variant kwargs from flags, the default results path, the results table, errors.

``scripts/evaluate.py``, ``scripts/make_results.py`` and ``scripts/loss_budget.py`` name an env variant
the same way (``--env``, ``--update``, ``--device``, ``--phase-range``, ``--env-kwargs``); the functions
here turn those flags into the kwargs that the env, the evaluator and ``baselines.load_agent`` take.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .. import RESOURCE_ENV_IDS
from ..families import EVALUATION_SEED, FAMILY_SPECS, family_of_env
from ..files import atomic_files, check_output, jsonable
from ..validation import check_float, check_int, check_non_negative_int, check_positive_int, cli_type

__all__ = ["EVALUATION_SEED_ARG", "FINITE_FLOAT", "NON_NEGATIVE_FLOAT", "NON_NEGATIVE_INT", "POSITIVE_FLOAT",
           "POSITIVE_INT", "TRAINING_SEED_ARG", "AgentFactory", "add_page_set_arguments", "add_seed_arguments",
           "default_results_path",
           "page_set_paths", "parse_env_kwargs", "parse_variant", "results_table", "run_command", "variant_kwargs",
           "write_page_set"]

# argparse ``type=`` of the scripts' numeric flags: a bad value exits 2 naming the flag and the rule
# (``argument --repetitions: must be an integer >= 1, got 0``), before anything runs.
POSITIVE_INT = cli_type(check_positive_int)
NON_NEGATIVE_INT = cli_type(check_non_negative_int)
FINITE_FLOAT = cli_type(check_float, float)
NON_NEGATIVE_FLOAT = cli_type(check_float, float, 0.0)
POSITIVE_FLOAT = cli_type(check_float, float, 0.0, low_open=True)
#: ``--seed`` of the evaluating scripts (evaluation seeds) and of training (below them).
EVALUATION_SEED_ARG = cli_type(check_int, int, EVALUATION_SEED)
TRAINING_SEED_ARG = cli_type(check_int, int, 0, EVALUATION_SEED - 1)

VARIANT_KEYS = ("update", "device", "phase_range")

#: What an analysis that needs agents takes: ``factory(name, env_id, variant, env_kwargs, seed) -> agent``,
#: the signature of ``baselines.registry.resolve_agent`` (the package never imports ``baselines``).
AgentFactory = Callable[[str, str, dict[str, Any], dict[str, Any], int], Any]


def phase_ranges(env_id: str) -> list[str]:
    """The phase ranges an env id offers (one: the env has no ``phase_range`` kwarg)."""
    return list(family_of_env(env_id).phase_ranges)


def variant_kwargs(env_id: str, update: str = "likelihood", device: str = "ideal",
                   phase_range: str | None = None) -> dict[str, Any]:
    """The variant kwargs shared by the env and ``baselines.load_agent``; ``phase_range`` only where it applies.

    Where the env has a ``phase_range`` kwarg it is always given (the env's default when ``None``), so
    that results file names and agent look-ups name it.
    """
    ranges = phase_ranges(env_id)
    if len(ranges) == 1:
        if phase_range is not None:
            with_ranges = sorted(i for s in FAMILY_SPECS.values() if len(s.phase_ranges) > 1 for i in s.env_ids)
            raise ValueError(f"--phase-range applies to {', '.join(with_ranges)} only, not {env_id}")
        return {"update": update, "device": device}
    if phase_range is not None and phase_range not in ranges:
        raise ValueError(f"--phase-range must be one of {ranges} for {env_id}, got {phase_range!r}")
    return {"update": update, "device": device, "phase_range": phase_range or family_of_env(env_id).default_range}


def _json_object(text: str, flag: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{flag} is not valid JSON: {err}") from None


def parse_env_kwargs(text: str, variant: dict[str, Any] | None = None) -> dict[str, Any]:
    """``--env-kwargs`` JSON as a dict; it may not repeat the variant kwargs (they have their own flags)."""
    extra = _json_object(text, "--env-kwargs")
    if not isinstance(extra, dict) or set(extra) & set(VARIANT_KEYS):
        raise ValueError("--env-kwargs must be a JSON object without update/device/phase_range (use the flags)")
    return extra


def parse_variant(text: str, flag: str = "--env-kwargs") -> dict[str, Any]:
    """A JSON object of variant kwargs only (``update``, ``device``, ``phase_range``): for a command without
    flags of its own for them, which looks up the shipped agents of that variant."""
    variant = _json_object(text, flag)
    if not isinstance(variant, dict) or not set(variant) <= set(VARIANT_KEYS):
        raise ValueError(f"{flag} must be a JSON object of variant kwargs {list(VARIANT_KEYS)} only, got {text}")
    return variant


def default_results_path(env_id: str, variant: dict[str, Any], agent_name: str, protocol: str,
                         results_dir: str | Path = "results") -> Path:
    """``results/<env>_<update>_<device>[_<phase range>]_<agent>_<protocol>.json``, lower case, no dashes."""
    parts = [env_id.removesuffix("-v0"), *variant.values(), Path(agent_name).stem, protocol]
    return Path(results_dir) / ("_".join(str(p) for p in parts).lower().replace("-", "") + ".json")


def results_table(results: dict[str, Any]) -> str:
    """A results file's summary as a text table (the strict mean's ± SE has the truths held fixed); a resource env's
    results as their RMSE against the limits."""
    if results["env"] in RESOURCE_ENV_IDS:
        r, limits = results, results["limits"]
        return "\n".join([
            f"{r['agent']['name']} on {r['env']} (task {r['task'] or '-'}, {r['env_kwargs']}), protocol "
            f"{r['protocol']} ({r['n_episodes']} episodes), {r['wall_time_s']:.1f} s",
            f"RMSE {r['rmse']:.4g} ± {r['rmse_se']:.2g}; RMSE x N / pi {r['rmse_over_heisenberg']:.3f} ± "
            f"{r['rmse_over_heisenberg_se']:.3f}; limits at N = {r['budget']:g}: pi/N {limits['heisenberg']:.4g}, "
            f"1/sqrt(N) {limits['sql']:.4g}, 1/sqrt(N F*) {limits['fisher_rate']:.4g}"])
    lines = [
        (f"{results['agent']['name']} on {results['env']} {results['variant']['update']}/"
         f"{results['variant']['device']}/{results['variant']['phase_range']}, protocol {results['protocol']} "
         f"({results['n_truths']} truths x {results['repetitions']} reps), {results['wall_time_s']:.1f} s"),
        f"{'N':>5} {'paper/bound':>12} {'strict/bound':>13} {'± SE':>7} {'outliers':>9}",
    ]
    for n, row in results["summary"].items():
        lines.append(f"{n:>5} {row['paper_metric_over_bound']:12.3f} {row['strict_mean_over_bound']:13.3f} "
                     f"{row['strict_mean_over_bound_se']:7.3f} {row['outlier_rate']:9.3f}")
    return "\n".join(lines)


def add_seed_arguments(parser: argparse.ArgumentParser) -> None:
    """``--seed`` (the protocol's, :data:`~interferometer_gym.families.EVALUATION_SEED`) and ``--check-seed`` (a
    second set, three times it): a page's figures on the official seed and on one of its own."""
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED,
                        help=f"the protocol's seed ({EVALUATION_SEED})")
    parser.add_argument("--check-seed", type=EVALUATION_SEED_ARG, default=3 * EVALUATION_SEED,
                        help=f"a second seed set ({3 * EVALUATION_SEED})")


def add_page_set_arguments(parser: argparse.ArgumentParser, docs: Path, quick_help: str) -> None:
    """The flags of a script that writes a *page set*, a generated page, its results JSON and its figure:
    ``--results`` (the page from saved results), ``--quick``, ``--out-dir`` (``docs``) and ``--overwrite``."""
    parser.add_argument("--results", help="write the page from these saved results instead of running")
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--out-dir", default=str(docs), help="where the page, results and figure go (docs/)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing files")


def page_set_paths(args: argparse.Namespace, names: Sequence[str]) -> list[Path]:
    """The page set's files ``names`` (page, results, figure) under ``--out-dir``, each checked before the run
    (:func:`~interferometer_gym.files.check_output`), so that an existing file without ``--overwrite`` fails before
    any work."""
    paths = [Path(args.out_dir) / name for name in names]
    for path in paths:
        check_output(path, args.overwrite, create_parent=True)
    return paths


def write_page_set(paths: Sequence[Path], overwrite: bool, text: str, saved: dict[str, Any], fig: Any) -> None:
    """Write the page ``text``, the results ``saved`` (JSON, in run order: the page's order) and the figure ``fig``
    (PNG) to ``paths``, all three or none (:func:`~interferometer_gym.files.atomic_files`)."""
    with atomic_files(paths, overwrite, ["w", "w", "wb"], create_parent=True) as (page, results, png):
        page.write(text)
        results.write(json.dumps(jsonable(saved), indent=1) + "\n")
        fig.savefig(png, format="png", dpi=120)
    print(f"wrote {', '.join(map(str, paths))}")


def run_command(main: Callable[[], Any]) -> int:
    """Run a script's ``main``; a bad argument or file (``TypeError``, ``ValueError``, ``OSError``) exits 2 with
    one line.

    Returns the exit status: ``main``'s own when it returns an int, else 0.
    """
    try:
        status = main()
    except (TypeError, ValueError, OSError) as err:  # the validators' TypeError: a value of the wrong kind
        message = " ".join(str(err).splitlines())  # one line, however the error was worded
        print(f"{Path(sys.argv[0]).name}: error: {message}", file=sys.stderr)
        return 2
    return status if isinstance(status, int) else 0
