"""The size of a mission's scene without rendering it: a generated scene is as large as the
mission says, a user's photo as large as its header says. Every process that places the paths
(the source, the agents, the launcher) must use the same size."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING

from uwmap.common.errors import MissionError
from uwmap.mission.model import SceneConfig

if TYPE_CHECKING:
    import numpy as np  # imported where it decodes: the mission package stays light


def scene_size_px(scene: SceneConfig) -> tuple[int, int]:
    """(width, height) of the scene in pixels."""
    if scene.kind != "file":
        return scene.width_px, scene.height_px
    assert scene.path is not None  # SceneConfig validates this
    path = Path(scene.path).expanduser()
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        raise MissionError(f"scene file {path}: no such file") from None
    if not path.is_file():
        raise MissionError(f"scene file {path}: not a file (a PNG, JPEG or TIFF image)")
    return _photo_size(str(path), stamp)


@functools.lru_cache(maxsize=8)
def _photo_size(path: str, stamp: int) -> tuple[int, int]:
    """From the file's header (Pillow decodes nothing for it); a format Pillow cannot
    read is decoded by OpenCV, as the source reads it."""
    from PIL import Image

    try:
        with Image.open(path) as header:
            return tuple(int(v) for v in header.size)  # type: ignore[return-value]
    except Exception:  # Pillow's many refusals: let OpenCV, the source's reader, decide
        pass
    image = decode_grey(Path(path), MissionError)
    return int(image.shape[1]), int(image.shape[0])


def decode_grey(path: Path, error: type[MissionError]) -> np.ndarray:
    """A scene photo decoded to grey uint8 by OpenCV, as the source reads it; ``error``
    (a ``MissionError``) naming the file if it cannot be read or decoded."""
    import cv2
    import numpy as np

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise error(f"scene file {path}: cannot read: {exc.strerror}") from None
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if image is None:
        raise error(f"scene file {path}: not a readable PNG, JPEG or TIFF image")
    return image
