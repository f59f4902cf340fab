"""Image dimensions read from the JPEG / PNG header, without decoding.

A few hundred bytes can declare a 60000 x 60000 image; the decoder allocates what the header says before it
finds out that the data is missing. Reading the header first lets the codec refuse such an image (and count a
window's pixels against its budget) before any pixel is decoded. The parsers are deliberately strict: bytes
they cannot read are refused, never handed to the decoder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8"
#: start-of-frame markers (baseline, extended, progressive, lossless, arithmetic); not DHT C4, JPG C8, DAC CC.
JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
#: markers without a length field: TEM and the restart markers (SOI is consumed before the loop).
JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})


@dataclass(frozen=True)
class ImageHeader:
    format: Literal["jpeg", "png"]
    width: int
    height: int

    @property
    def pixels(self) -> int:
        return self.width * self.height


class ImageHeaderError(ValueError):
    """The bytes are not a JPEG or PNG whose size can be read from the header."""


def read_header(data: bytes) -> ImageHeader:
    if data.startswith(PNG_SIGNATURE):
        return _png(data)
    if data.startswith(JPEG_SOI):
        return _jpeg(data)
    raise ImageHeaderError(f"is neither a JPEG nor a PNG (starts with {data[:8].hex() or 'nothing'})")


def _png(data: bytes) -> ImageHeader:
    # the IHDR chunk must come first: length (13), type, width, height (big-endian uint32)
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise ImageHeaderError("is a PNG without an IHDR chunk")
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    return _checked("png", width, height)


def _jpeg(data: bytes) -> ImageHeader:
    i, n = 2, len(data)
    while i + 1 < n:
        if data[i] != 0xFF:
            raise ImageHeaderError(f"is a JPEG with stray bytes at offset {i} before its frame header")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in JPEG_STANDALONE:
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before them
            break
        if i + 4 > n:
            break
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if length < 2:
            raise ImageHeaderError(f"is a JPEG with a segment of length {length} at offset {i}")
        if marker in JPEG_SOF:
            if i + 9 > n:
                break
            # segment: length (2), precision (1), height (2), width (2), ...
            height, width = int.from_bytes(data[i + 5:i + 7], "big"), int.from_bytes(data[i + 7:i + 9], "big")
            return _checked("jpeg", width, height)
        i += 2 + length
    raise ImageHeaderError("is a JPEG without a frame header (SOF marker)")


def _checked(fmt: Literal["jpeg", "png"], width: int, height: int) -> ImageHeader:
    if width <= 0 or height <= 0:
        raise ImageHeaderError(f"is a {fmt.upper()} whose header declares {width} x {height} pixels")
    return ImageHeader(fmt, width, height)
