"""The frames an agent keeps for later registrations, most of them losslessly compressed.

An agent keeps every own frame and every image it received, for as long as the mission
lasts: 16 KB a 128 x 128 frame, 16 MB an agent over 1,000 steps. Registration asks for few
of them a step, and through a cache of prepared frames (``frontend``): so the newest
``RAW_FRAMES`` are held as they are and the older ones as PNG (a sea floor compresses by
1.6-1.8 times), decoded when asked for. PNG is lossless: a frame comes back bit for bit,
so registrations, images sent and the maps are exactly as with the arrays held.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, MutableMapping

import cv2
import numpy as np

from uwmap.common.vertex import VertexRef

RAW_FRAMES = 16  # the newest frames held as arrays: consecutive pairs, this step's images
PNG_LEVEL = 1  # zlib's fastest: as small as level 3 on these frames, in less time


class FrameStore(MutableMapping[VertexRef, np.ndarray]):
    """Frames by vertex, in the order they came (a dict's): the newest ``raw`` as arrays,
    the older as PNG bytes; a frame PNG cannot hold (not 2-D 8 or 16 bit grey) stays an
    array."""

    def __init__(self, raw: int = RAW_FRAMES) -> None:
        self.raw = raw
        self._held: dict[VertexRef, np.ndarray | bytes] = {}
        self._newest: deque[VertexRef] = deque()

    def __setitem__(self, ref: VertexRef, image: np.ndarray) -> None:
        self._held[ref] = image
        self._newest.append(ref)
        while len(self._newest) > self.raw:
            self._compress(self._newest.popleft())

    def __getitem__(self, ref: VertexRef) -> np.ndarray:
        held = self._held[ref]
        if isinstance(held, np.ndarray):
            return held
        return cv2.imdecode(np.frombuffer(held, dtype=np.uint8), cv2.IMREAD_UNCHANGED)

    def __delitem__(self, ref: VertexRef) -> None:
        del self._held[ref]

    def __contains__(self, ref: object) -> bool:
        return ref in self._held

    def __iter__(self) -> Iterator[VertexRef]:
        return iter(self._held)

    def __len__(self) -> int:
        return len(self._held)

    def held_bytes(self) -> int:
        """What the frames take: arrays by their buffers, compressed ones by their bytes."""
        return sum(h.nbytes if isinstance(h, np.ndarray) else len(h) for h in self._held.values())

    def _compress(self, ref: VertexRef) -> None:
        image = self._held.get(ref)
        # a 2-D grey frame decodes to exactly its shape and type
        if not isinstance(image, np.ndarray) or image.ndim != 2:
            return
        if image.dtype not in (np.uint8, np.uint16):
            return
        ok, png = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
        if ok and png.nbytes < image.nbytes:
            self._held[ref] = png.tobytes()
