"""The launcher: runs a mission's processes, evaluates the maps, writes the report.

``run`` starts and watches the children (``children``) and records the truth and clock;
``evaluation`` (pure) measures map errors; ``results``, ``report``, ``plots``,
``mosaic_sheet`` and ``link_summary`` turn a run folder into metrics and pictures;
``recording`` merges the processes' Rerun recordings; ``sweep`` (pure) and
``sweep_plots`` lay out and summarise a grid of runs. Commands: ``cmd_run``,
``cmd_experiment``, ``cmd_sweep``, ``cmd_view``.
"""
