"""The jobs behind the commands: one module per command, each a plain function.

``gflqr-cas`` (:mod:`gflqr_cas.cli`) only parses, calls one job and prints; tests,
notebooks and scripts call the same functions and get exactly what a user gets.

- :mod:`.simulate` one static-LQR closed loop
- :mod:`.baseline` the per-case optimal static LQR table (and ``baseline.csv``)
- :mod:`.train` a GA training run in a run directory (:class:`.train.TrainRequest`;
  the presets are data in :mod:`.presets`)
- :mod:`.polish` greedy local search on a trained controller
- :mod:`.explain` rule tables and a per-step trace
- :mod:`.figures` the figures (``plot``), and the single comparison case
- :mod:`.robustness` the Monte Carlo study (run and resume)
- :mod:`.report` Markdown and self-contained HTML report
- :mod:`.fmu` FMU export and validation

Shared checks (model options, angles, output paths, Dask) are in :mod:`.common`,
progress bars in :mod:`.progress`. Nothing is imported here, so that importing the
package (and ``gflqr-cas --help``) stays fast.
"""
