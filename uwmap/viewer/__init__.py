"""The live map in Rerun, for every process that logs one.

- ``protocol``: the ``Viewer`` Protocol and ``NullViewer`` (numpy only: cheap to import);
- ``recording``: the application and recording ids every process of a run shares;
- ``flags``: the command-line flags and ``viewer_from_args``, which picks the viewer;
- ``rerun_viewer``: ``RerunViewer``, the Protocol logged to a Rerun recording stream;
- ``background``: ``BackgroundViewer``, which runs a viewer's calls on a worker thread;
- ``blueprint``: entity paths, colours and the default layout.

Rerun itself is imported only by the last three, and only when a process logs.
"""

from uwmap.viewer.protocol import NullViewer, Viewer

__all__ = ["NullViewer", "Viewer"]
