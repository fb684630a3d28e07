"""Sweeps of the offline closed loop (``rwbike sweep``): configuration, executors, results.

See docs/recoverability.md. :mod:`.config` reads and checks a sweep file and makes its
cases; :mod:`.executor` runs tasks on local processes or a Dask cluster; :mod:`.runner`
runs a sweep into its folder (:mod:`.table`), with a progress bar (:mod:`.progress`) and
figures (:mod:`.plots`).
"""
