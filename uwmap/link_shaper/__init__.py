"""The link shaper: the acoustic channel between robots as its own process.

Pure parts: ``token_bucket``, ``queues``, ``channel``, ``impairments``, ``topology``,
``accounting``, ``stats_wire``, ``gate``, ``shaper`` and ``factory``; ``process`` and
``cmd_shaper`` add Zenoh and the command line, ``output`` writes the run folder.
"""
