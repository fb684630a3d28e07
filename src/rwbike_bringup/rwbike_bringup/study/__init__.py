"""The paper's study over ROS 2 (``rwbike demo``): every scenario as real processes, one bag
per run, a report.

Each (strategy, initial tilt, sensing) of the paper's Section 4 runs as the real loop in
lockstep, recorded into a bag; the bags are analysed as ``rwbike analyze`` does and the
criteria go beside the paper's Tables 2 and 3 and the offline closed loop. The modules, by
concern:

- :mod:`.spec`: what is run (:class:`~.spec.RunSpec`, :func:`~.spec.study_runs`,
  :class:`~.spec.StudySettings`, the timing, the topics, the command lines);
- :mod:`.runner`: how (the staged start of each run on the one process starter, its
  attempts, the runs in parallel, :func:`~.runner.run_study`);
- :mod:`.checks`: is a bag the whole clean run (complete, clean, the held start and its
  release, a calibrated filter);
- :mod:`.results`: the runs' results, the tables, ``results.json``, the environment;
- :mod:`.report`: ``report.md`` and the figures.

``docs/reproduction.md`` (The study over ROS 2) reads a study; ``docs/architecture.md``
(Starting the processes) says why the processes start in stages.
"""
