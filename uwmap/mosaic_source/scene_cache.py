"""Where the scene comes from on disk: a user's image, or the generated one cached between
runs (the one module of the source that touches files besides the process entries).

The cache lives in ``SceneConfig.cache_dir``, else ``$XDG_CACHE_HOME/uwmap``, else
``~/.cache/uwmap``; each scene is one ``.npy`` named by a hash of the generator version and
its parameters, written to a temporary file and renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from uwmap.mission.model import SceneConfig
from uwmap.mission.scene_size import decode_grey
from uwmap.mosaic_source.scene import GENERATOR_VERSION, SceneError, generate_scene


def cache_dir(configured: str | None = None) -> Path:
    """The cache directory to use (not created)."""
    if configured:
        return Path(configured).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "uwmap"


def cache_key(*, width_px: int, height_px: int, seed: int) -> str:
    """A stable name for one generated scene."""
    params = {"v": GENERATOR_VERSION, "w": width_px, "h": height_px, "seed": seed}
    digest = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]
    return f"scene-{width_px}x{height_px}-{digest}.npy"


def cached_scene(*, width_px: int, height_px: int, seed: int, directory: Path) -> np.ndarray:
    """The generated scene, read from the cache or generated and stored there."""
    path = directory / cache_key(width_px=width_px, height_px=height_px, seed=seed)
    try:
        scene = np.load(path, allow_pickle=False)
        if scene.shape == (height_px, width_px) and scene.dtype == np.uint8:
            return scene
    except (OSError, ValueError):
        pass  # missing or damaged: generate it again
    scene = generate_scene(width_px=width_px, height_px=height_px, seed=seed)
    tmp_name = None
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, suffix=".tmp", delete=False) as tmp:
            tmp_name = tmp.name
            np.save(tmp, scene, allow_pickle=False)
        os.replace(tmp_name, path)
    except OSError:
        if tmp_name is not None:
            Path(tmp_name).unlink(missing_ok=True)
        # a read-only cache costs time on the next run, nothing else
    return scene


def read_scene_file(path: str | Path, *, min_width_px: int, min_height_px: int) -> np.ndarray:
    """A user's PNG, JPEG or TIFF as grey uint8 (colour converted once, on reading)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise SceneError(f"scene file {path}: no such file")
    image = decode_grey(path, SceneError)
    height, width = image.shape
    if width < min_width_px or height < min_height_px:
        raise SceneError(
            f"scene file {path}: {width}x{height} px is too small, needs at least "
            f"{min_width_px}x{min_height_px} (twice the frame size)"
        )
    return image


def scene_from_config(config: SceneConfig, *, frame_px: int) -> np.ndarray:
    """The mission's scene: the user's file, or the generated sea floor (cached)."""
    if config.kind == "file":
        assert config.path is not None  # SceneConfig validates this
        return read_scene_file(config.path, min_width_px=2 * frame_px, min_height_px=2 * frame_px)
    return cached_scene(
        width_px=config.width_px,
        height_px=config.height_px,
        seed=config.seed,
        directory=cache_dir(config.cache_dir),
    )
