"""Analyses behind the scripts, importable from Python; each ``scripts/*.py`` parses arguments and calls them.

- :mod:`.cli`: what the command lines share: variant kwargs from flags, the default results path, the
  results table, one-line errors.
- :mod:`.leaderboard`: the leaderboard page and figure from ``results/*.json``, and the driver that
  evaluates every leaderboard entry (``scripts/leaderboard.py``, ``scripts/make_results.py``).
- :mod:`.loss_budget`: where an agent loses to the bound, probes or filter (``scripts/loss_budget.py``).
- :mod:`.reproduction`: the paper's figures and claim checks (``scripts/reproduce_paper.py``), over the runs
  of :mod:`.reproduction_runs` (scales, the shipped runs, the evaluation cache).
- :mod:`.benchmark`: update-kernel and env speed against NumPy and QInfer, its targets and page
  (``scripts/benchmark.py``), over the workloads of :mod:`.benchmark_workloads`.
- :mod:`.learned_report`: learned updates against the likelihood (``scripts/learned_report.py``).

The package never imports ``baselines``: where an analysis needs agents it takes an *agent factory*
``factory(name, env_id, variant, env_kwargs, seed) -> agent`` (the signature of
``baselines.registry.resolve_agent``, which the scripts pass). Pages are written by
:func:`interferometer_gym.files.write_page`; nothing is replaced without ``overwrite``.
"""
