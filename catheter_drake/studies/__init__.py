"""Studies: sweeps and Monte Carlo runs of a scenario on Dask distributed (DESIGN.md section 11).

:mod:`.spec` (the study file), :mod:`.cases` (its cases, reproducible from the seed),
:mod:`.task` (one case in a worker), :mod:`.runner` (the Dask side), :mod:`.results`
(part files and the Parquet table), :mod:`.outputs` (summary fields kept),
:mod:`.report` (summary.md and plots). Console command: ``catheter-study``.
"""
