"""The robot agent: one robot's registration, pose graph, loop search and exchange.

Pure parts (arrays in, values out; no Zenoh, no Rerun, no files): ``registration/``
(spectral registration of two frames), ``frontend`` (frames to edges), ``graph`` and
``estimates`` (the joint pose graph on iSAM2), ``loop_search``, ``strategy`` (which images
to send), ``outbox``, ``messages``, ``codec``, ``compact`` and ``updates`` (what goes on the
link, and its bytes), ``pose`` (conventions), ``mosaic``, ``state`` (everything one agent
knows) and ``agent`` (one step). ``view`` turns the state into ``Viewer`` calls;
``outputs`` writes the run folder; ``process`` and ``cmd_agent`` add Zenoh and the command
line.
"""
