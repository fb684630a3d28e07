"""The workspace's timing figures (``make bench``): printed, never asserted.

``python -m rwbike_bringup.bench [--only core,ros,bags,sweep] [--quick] [--json]``
(:mod:`.cli`). The figures are a list of sections, each a function of the parsed options
that returns titled tables (:mod:`.framework`):

- :mod:`.core`: one control computation per strategy, solver and horizon (no ROS);
- :mod:`.ros`: the three-process loop: lockstep real-time factor, realtime latency and
  period jitter, beside plain reference loops (:mod:`.references`), with the statistics of
  :mod:`.stats`;
- :mod:`.bags`: the recorder's sustained rate, the analysis time per recorded minute, the
  bag writer;
- :mod:`.sweep`: the robustness sweep on 1 and 2 local workers and a Dask cluster.

This machine is noisy (two shared cores), so every section measures a plain reference in the
same run and gives the figures also as ratios to it. What each figure means and how to read
it: ``docs/benchmarks.md``.
"""
