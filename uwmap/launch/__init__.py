"""The launcher: runs a mission's processes, evaluates the maps, writes the report.

``run`` starts and watches the children (``children``) and records the truth and clock;
``evaluation`` (pure) measures map errors; ``results``, ``report``, ``plots``,
``mosaic_sheet`` and ``link_summary`` turn a run folder into metrics and pictures;
``recording`` merges the processes' Rerun recordings. Commands: ``cmd_run``,
``cmd_experiment``, ``cmd_view``.
"""
