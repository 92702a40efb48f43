"""``fxt campaign``: scenario x controller x payload matrices, fixed-time evidence, robustness and
Monte Carlo, run locally or on a Dask cluster, reported as metrics.csv/json, PNG figures and report.md.

Modules: presets (task matrices as data), tasks (the pure task function), executors (serial,
process pool, Dask), evidence (reaching time against |s0|), figures, report, cli.
"""
