"""Lean JPEG for the acoustic link: send the entropy-coded scan, rebuild the header.

A grey frame as OpenCV writes it (``cv2.imencode('.jpg', img, [IMWRITE_JPEG_QUALITY, q])``,
libjpeg-turbo, baseline, default parameters) is::

    SOI | APP0 (JFIF) | DQT | SOF0 | DHT (DC 0) | DHT (AC 0) | SOS | scan data | EOI

Everything but the scan data is the same for every frame of one shape and quality: 328 header
bytes plus the 2-byte EOI for any grey frame and any quality 1..100 (the tables are 8-bit:
libjpeg's ``jpeg_set_quality`` forces baseline). ``strip_header`` sends only the scan,
``rebuild`` puts the 330 bytes back. That is safe because

- both ends know the frame shape (mission config) and the JPEG quality (strategy);
- SOF0 only holds the precision (8), the shape and the one component (id 1, 1x1 sampling,
  table 0): fixed by the shape;
- DQT is the Annex K luminance table scaled by the quality (libjpeg's ``jpeg_set_quality``);
- DHT holds the standard Annex K luminance DC and AC Huffman tables: OpenCV leaves
  ``IMWRITE_JPEG_OPTIMIZE`` off by default, so libjpeg never fits tables to the image;
- APP0 is a fixed JFIF 1.01 block (aspect 1:1, no thumbnail), SOS a fixed one-component
  baseline scan (Ss 0, Se 63, Ah Al 0).

So the header does not depend on the image: checked (OpenCV 4.x with libjpeg-turbo
3.1) for constant, noise, checkerboard and gradient frames of shapes 1x1, 8x300, 64x64,
127x129 and 128x128 at every quality 1..100, and 1080x1920 at q30 (and in
``tests/test_lean_jpeg.py``). It does depend on the encoder's parameters: optimized Huffman
tables (``IMWRITE_JPEG_OPTIMIZE=1``), progressive mode, a restart interval (a DRI segment), a
separate luma quality, colour input or another encoder all give another header, which
``strip_header`` refuses (``ValueError`` naming the differing segment) -- the caller then
sends the full JPEG. The template is derived from the local OpenCV build by encoding a constant
frame, so both ends must run OpenCV builds that write the same header (the tables come from the
standard, but e.g. the JFIF block or the quality scaling are the library's choice); comparing
``header_template`` (or a hash of it) at mission set-up catches a mismatch, which would
otherwise show only as a rebuilt JPEG that fails ``codec.check_jpeg`` or decodes to other
pixels.

Measured (``bench/lean_jpeg.py``: the 120 non-overlapping 128x128 tiles of the real sand photo
``shared/data/seabed_sand_1920x1080.png``, grey, full resolution), mean bytes per frame, full
JPEG -> scan: q30 859 -> 529 (38 % saved); q20 739 -> 409 (45 %); q50 1,054 -> 724 (31 %).
The same tiles downsampled to 64x64 (``cv2.INTER_AREA``): q30 520 -> 190 (63 %); q20
470 -> 140 (70 %); q50 601 -> 271 (55 %). The saving is always exactly 330 bytes.
At 4800 bit/s, 330 bytes are 0.55 s of link time per frame; at 300 bit/s, 8.8 s.
"""

from __future__ import annotations

import functools
import operator

import cv2
import numpy as np

SOI, EOI = b"\xff\xd8", b"\xff\xd9"
EOI_BYTES = len(EOI)
MAX_SCAN_BYTES = 1 << 20  # 1 MiB: far above any frame this link carries
MAX_SIDE = 0xFFFF  # SOF holds 16-bit height and width

_SOS = 0xDA
_NAMES = {
    0xC0: "SOF0 (baseline)",
    0xC1: "SOF1 (extended)",
    0xC2: "SOF2 (progressive)",
    0xC3: "SOF3 (lossless)",
    0xC4: "DHT (Huffman tables)",
    0xCC: "DAC (arithmetic coding)",
    0xD8: "SOI",
    0xD9: "EOI",
    0xDA: "SOS (start of scan)",
    0xDB: "DQT (quantisation tables)",
    0xDD: "DRI (restart interval)",
    0xFE: "COM (comment)",
}


def _name(marker: int) -> str:
    if marker in _NAMES:
        return _NAMES[marker]
    if 0xC0 <= marker <= 0xCF:
        return f"SOF{marker - 0xC0}"
    if 0xD0 <= marker <= 0xD7:
        return f"RST{marker - 0xD0}"
    if 0xE0 <= marker <= 0xEF:
        return f"APP{marker - 0xE0}"
    return f"marker 0x{marker:02X}"


# --- validation -----------------------------------------------------------------------


def _check_quality(quality: object) -> int:
    if isinstance(quality, bool):
        raise ValueError(f"JPEG quality {quality!r}: not an integer")
    try:
        value = operator.index(quality)
    except TypeError:
        raise ValueError(f"JPEG quality {quality!r}: not an integer") from None
    if not 1 <= value <= 100:
        raise ValueError(f"JPEG quality {value}: must be 1..100")
    return value


def _check_shape(frame_shape: object) -> tuple[int, int]:
    try:
        height, width = frame_shape  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ValueError(f"frame shape {frame_shape!r}: must be (height, width)") from None
    sides = []
    for side in (height, width):
        if isinstance(side, bool):
            raise ValueError(f"frame shape {frame_shape!r}: sides must be integers")
        try:
            sides.append(operator.index(side))
        except TypeError:
            raise ValueError(f"frame shape {frame_shape!r}: sides must be integers") from None
    if not all(1 <= side <= MAX_SIDE for side in sides):
        raise ValueError(f"frame shape {tuple(sides)}: sides must be 1..{MAX_SIDE}")
    return sides[0], sides[1]


# --- marker walking -------------------------------------------------------------------


def _segments(jpeg: bytes) -> list[tuple[int, int, int]]:
    """(marker, start, end) of each segment from SOI through SOS, walking the 2-byte
    big-endian lengths; ``end`` of the SOS segment is where the scan data starts."""
    if jpeg[:2] != SOI:
        raise ValueError("not a JPEG: no SOI marker")
    segments = [(0xD8, 0, 2)]
    pos = 2
    while True:
        if pos + 4 > len(jpeg):
            raise ValueError(f"JPEG header truncated at byte {pos}")
        if jpeg[pos] != 0xFF:
            raise ValueError(f"JPEG header: byte {pos} is 0x{jpeg[pos]:02X}, not a marker")
        marker = jpeg[pos + 1]
        if marker in (0x00, 0x01, 0xFF) or 0xD0 <= marker <= 0xD9:
            # fill bytes, TEM, RSTn, SOI and EOI carry no length: none belongs in a header
            raise ValueError(f"JPEG header: unexpected {_name(marker)} at byte {pos}")
        length = int.from_bytes(jpeg[pos + 2 : pos + 4], "big")
        end = pos + 2 + length
        if length < 2 or end > len(jpeg):
            raise ValueError(f"JPEG header: {_name(marker)} at byte {pos} has bad length {length}")
        segments.append((marker, pos, end))
        if marker == _SOS:
            return segments
        pos = end


def _header_end(jpeg: bytes) -> int:
    return _segments(jpeg)[-1][2]


def _is_sof(marker: int) -> bool:
    return 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC)


def _describe_sof(segment: bytes) -> str:
    if len(segment) < 10:
        return "truncated"
    precision = segment[4]
    height = int.from_bytes(segment[5:7], "big")
    width = int.from_bytes(segment[7:9], "big")
    components = segment[9]
    return f"{precision}-bit {height}x{width}, {components} component(s)"


def _difference(jpeg: bytes, template: bytes, frame_shape: tuple[int, int], quality: int) -> str:
    """What in ``jpeg``'s header differs from ``template`` (whose header is known to differ)."""
    ours = _segments(template)
    try:
        theirs = _segments(jpeg)
    except ValueError as error:
        return str(error)
    # the frame first (shape, precision, components, coding process): the likeliest cause
    sof_t = [(m, s, e) for m, s, e in ours if _is_sof(m)]
    sof_j = [(m, s, e) for m, s, e in theirs if _is_sof(m)]
    if not sof_j:
        return "no SOF (frame) segment before the scan"
    (m_t, s_t, e_t), (m_j, s_j, e_j) = sof_t[0], sof_j[0]
    if m_t != m_j or template[s_t:e_t] != jpeg[s_j:e_j]:
        return (
            f"{_name(m_j)}: {_describe_sof(jpeg[s_j:e_j])}, template {_name(m_t)}: "
            f"{_describe_sof(template[s_t:e_t])} (frame {frame_shape})"
        )
    for (m_t, s_t, e_t), (m_j, s_j, e_j) in zip(ours, theirs, strict=False):
        if m_t != m_j:
            return f"{_name(m_j)} at byte {s_j} where the template has {_name(m_t)}"
        if template[s_t:e_t] == jpeg[s_j:e_j]:
            continue
        if m_t == 0xDB:
            return f"{_name(m_t)} differ from quality {quality}'s"
        if m_t == 0xC4:
            return f"{_name(m_t)} differ from the standard ones (optimized or another encoder)"
        return f"{_name(m_t)} at byte {s_j} differs from the template's"
    if len(theirs) != len(ours):
        return f"{len(theirs)} header segments, the template has {len(ours)}"
    return "header differs from the template"  # same segments, so unreachable


# --- the API --------------------------------------------------------------------------


@functools.lru_cache(maxsize=32)
def _template(height: int, width: int, quality: int) -> bytes:
    frame = np.full((height, width), 128, dtype=np.uint8)
    ok, buffer = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"OpenCV cannot encode a {height}x{width} frame")
    jpeg = buffer.tobytes()
    return jpeg[: _header_end(jpeg)]


def header_template(frame_shape: tuple[int, int], quality: int) -> bytes:
    """The header (SOI through the SOS segment) OpenCV writes for a grey uint8 frame of
    ``frame_shape`` at ``quality``: the same for every image (see the module docstring).

    Cached (``functools.lru_cache`` on the validated ``(height, width, quality)``; the cache
    is reachable as ``header_template.cache_info`` / ``cache_clear``)."""
    height, width = _check_shape(frame_shape)
    return _template(height, width, _check_quality(quality))


header_template.cache_info = _template.cache_info  # type: ignore[attr-defined]
header_template.cache_clear = _template.cache_clear  # type: ignore[attr-defined]


def strip_header(jpeg: bytes, frame_shape: tuple[int, int], quality: int) -> bytes:
    """The entropy-coded scan of ``jpeg`` (after SOS, before the final EOI).

    Raises ``ValueError`` naming what differs unless ``jpeg``'s header is byte-identical to
    ``header_template(frame_shape, quality)``, it ends with EOI, and the scan between holds
    no marker (every 0xFF is stuffed with 0x00): then send the full JPEG instead."""
    template = header_template(frame_shape, quality)
    jpeg = _as_bytes(jpeg, "jpeg")
    if jpeg[: len(template)] != template:
        raise ValueError(
            f"JPEG header does not match the template: "
            f"{_difference(jpeg, template, _check_shape(frame_shape), quality)}"
        )
    if len(jpeg) < len(template) + EOI_BYTES or jpeg[-EOI_BYTES:] != EOI:
        raise ValueError("JPEG does not end with an EOI marker")
    scan = jpeg[len(template) : -EOI_BYTES]
    _check_scan_size(scan)
    data = np.frombuffer(scan, dtype=np.uint8)
    if data[-1] == 0xFF:
        raise ValueError("scan data ends with a fill byte 0xFF")
    ff = np.flatnonzero(data[:-1] == 0xFF)
    if ff.size and np.any(data[ff + 1] != 0x00):
        at = int(ff[np.flatnonzero(data[ff + 1] != 0x00)[0]])
        raise ValueError(
            f"{_name(int(data[at + 1]))} inside the scan data at byte {len(template) + at}"
        )
    return scan


def rebuild(scan: bytes, frame_shape: tuple[int, int], quality: int) -> bytes:
    """``header_template(frame_shape, quality) + scan + EOI``: the JPEG ``strip_header``
    took ``scan`` from, bit for bit. Only assembles: the receiver decodes and checks it.

    Raises ``ValueError`` for a bad shape or quality and for an empty scan or one of more
    than ``MAX_SCAN_BYTES``; ``TypeError`` unless ``scan`` is bytes-like."""
    template = header_template(frame_shape, quality)
    scan = _as_bytes(scan, "scan")
    _check_scan_size(scan)
    return template + scan + EOI


def _as_bytes(data: object, what: str) -> bytes:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"{what} must be bytes, not {type(data).__name__}")
    return bytes(data)


def _check_scan_size(scan: bytes) -> None:
    if not scan:
        raise ValueError("empty scan data")
    if len(scan) > MAX_SCAN_BYTES:
        raise ValueError(f"scan of {len(scan)} bytes, more than {MAX_SCAN_BYTES}")
