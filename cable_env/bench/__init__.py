"""The benchmark side of ``cable_env``: evaluation, metrics, audit, scoring, reporting, CLI.

Layers (each a module of one concept):

- :mod:`~cable_env.bench.evaluation`: batched rollouts of any policy on fixed seeds;
- :mod:`~cable_env.bench.metrics`: per-episode metrics and their aggregation over seeds;
- :mod:`~cable_env.bench.scoring`: per-track aggregates no scenario dominates (ratios to
  msmc, normalised score, probability of improvement) with stratified bootstrap
  intervals, ranks and the leave-one-scenario-out check;
- :mod:`~cable_env.bench.reporting`: tables, result files and the leaderboard;
- :mod:`~cable_env.bench.figures`: the paper-style figures, error against time, Pareto;
- :mod:`~cable_env.bench.files`: atomic output files (through symlinks, devices in place,
  the usual mode, sets replaced together);
- :mod:`~cable_env.bench.policies`: the policy registry (the ``cable_env.policies``
  entry points) and the loader of users' ``module:attribute`` controllers;
- :mod:`~cable_env.bench.running`: one policy on every scenario, for the commands;
- :mod:`~cable_env.bench.board`: the leaderboard, ``--merge`` and ``--ray``;
- :mod:`~cable_env.bench.provenance`: the git commit results record;
- :mod:`~cable_env.bench.commandline`: the one-line errors every command line shares;
- :mod:`~cable_env.bench.cli`: what ``evaluate.py`` does once its arguments are parsed.

Nothing here is imported by ``import cable_env``; the physics and the environments do not
depend on this package. The old flat names (``cable_env.evaluation``, ``cable_env.metrics``,
``cable_env.reporting``, ``cable_env.cli``) stay importable and are these same modules.
"""
