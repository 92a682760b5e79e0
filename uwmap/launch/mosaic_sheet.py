"""One picture of every robot's photomosaic side by side (each rendered by its agent)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from uwmap.common.run_layout import MOSAIC_FILE


def compose_mosaics(path: Path, robot_dirs: list[Path], width_px: int = 1600) -> bool:
    """Tile the agents' ``mosaic.png`` files into one sheet; False if none exists."""
    images = []
    for folder in robot_dirs:
        image = cv2.imread(str(folder / MOSAIC_FILE), cv2.IMREAD_COLOR)
        if image is not None:
            label = folder.name.replace("_", " ")
            cv2.putText(image, label, (12, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (0, 255, 255), 2)
            images.append(image)
    if not images:
        return False
    columns = min(2, len(images))
    rows = math.ceil(len(images) / columns)
    cell_w = width_px // columns
    cell_h = max(int(round(img.shape[0] * cell_w / img.shape[1])) for img in images)
    sheet = np.zeros((rows * cell_h, columns * cell_w, 3), np.uint8)
    for index, image in enumerate(images):
        scale = min(cell_w / image.shape[1], cell_h / image.shape[0])
        resized = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        top, left = (index // columns) * cell_h, (index % columns) * cell_w
        sheet[top : top + resized.shape[0], left : left + resized.shape[1]] = resized
    cv2.imwrite(str(path), sheet)
    return True
