"""Experiments over many runs of the reference engine: a sweep over axes of the scenario and
seeds (``sweep_file``, ``points``), run on a Dask cluster (``cluster``, ``execute``), kept as it
goes (``journal``), summarised (``tables``) and plotted (``plots``); and the gains tuned with
Optuna on the same cluster (``tune``). docs/experiments.md is the user's guide."""
