"""What several processes share, defined once.

``errors`` (the exception base and exit codes), ``keys`` (Zenoh key expressions),
``wire`` (clock, frame, truth, done and link headers), ``vertex`` (``VertexRef``),
``frames`` (frame-to-world and angle wrapping), ``run_layout`` (the run folder's names),
``tum`` (trajectory files); ``connection`` and ``cli_args`` (the shared flags, no Zenoh);
``session``, ``liveliness`` and ``process`` (the Zenoh side every process uses).
"""
