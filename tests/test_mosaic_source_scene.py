"""The scene: deterministic, cached atomically, or a user's image with clear errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from uwmap.cli import main as uwmap
from uwmap.common.errors import EXIT_USAGE
from uwmap.mission.model import SceneConfig
from uwmap.mosaic_source.scene import SceneError, generate_scene
from uwmap.mosaic_source.scene_cache import cached_scene, read_scene_file, scene_from_config


def test_same_seed_same_bytes_other_seed_other_floor() -> None:
    first = generate_scene(width_px=512, height_px=384, seed=5)
    assert first.shape == (384, 512) and first.dtype == np.uint8
    assert first.tobytes() == generate_scene(width_px=512, height_px=384, seed=5).tobytes()
    assert not np.array_equal(first, generate_scene(width_px=512, height_px=384, seed=6))
    assert first.std() > 5  # texture, not a flat grey


def test_cache_round_trip_leaves_no_temporary(tmp_path: Path) -> None:
    made = cached_scene(width_px=400, height_px=300, seed=1, directory=tmp_path / "c")
    files = list((tmp_path / "c").iterdir())
    assert len(files) == 1 and files[0].suffix == ".npy"
    again = cached_scene(width_px=400, height_px=300, seed=1, directory=tmp_path / "c")
    assert np.array_equal(made, again)
    config = SceneConfig(width_px=400, height_px=300, seed=1, cache_dir=str(tmp_path / "c"))
    assert np.array_equal(scene_from_config(config, frame_px=128), made)


def test_user_scene_in_colour_becomes_grey(tmp_path: Path) -> None:
    colour = np.zeros((300, 280, 3), np.uint8)
    colour[..., 2] = 200  # red
    cv2.imwrite(str(tmp_path / "floor.png"), colour)
    grey = read_scene_file(tmp_path / "floor.png", min_width_px=256, min_height_px=256)
    assert grey.shape == (300, 280) and abs(int(grey.mean()) - 60) <= 2


@pytest.mark.parametrize("case", ["missing", "unreadable", "too_small"])
def test_bad_user_scene_is_one_clear_error(tmp_path: Path, case: str, capsys) -> None:
    path = tmp_path / "floor.png"
    if case == "unreadable":
        path.write_bytes(b"not an image at all")
    elif case == "too_small":
        cv2.imwrite(str(path), np.zeros((200, 900), np.uint8))
    expected = {"missing": "no such file", "unreadable": "not a readable", "too_small": "too small"}
    with pytest.raises(SceneError, match=expected[case]):
        read_scene_file(path, min_width_px=256, min_height_px=256)
    code = uwmap(
        [
            "scene",
            "--set",
            "scene.kind='file'",
            "--set",
            f"scene.path='{path}'",
            "--out",
            str(tmp_path / "p.png"),
        ]
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected[case] in err, err
    # the user's scene file is what the user wrote, as a mission is: a usage error
    assert code == EXIT_USAGE, (code, err)
