"""Reading camera images from files, with limits checked before decoding.

A file is read up to MAX_IMAGE_BYTES; its header (Pillow, without decoding the pixels) must
name a format and a size of at most MAX_IMAGE_PIXELS before OpenCV decodes it, so a small file
that would decode to gigabytes (a "decompression bomb") or ``/dev/zero`` fails with a clear
InvalidImageError instead of exhausting memory.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import cv2
import numpy as np

from models.errors import InvalidImageError
from models.files import MB, read_bounded

MAX_IMAGE_BYTES = 64 * MB
MAX_IMAGE_PIXELS = 40_000_000  # 40 Mpx: at most ~120 MB as RGB uint8
FORMATS = ("PNG", "JPEG", "BMP", "TIFF", "PPM", "WEBP")


def image_header(data: bytes, where: str) -> tuple[str, int, int]:
    """(format, width, height) of an encoded image, from its header only."""
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Pillow's DecompressionBombWarning: checked below
            with Image.open(io.BytesIO(data)) as im:
                fmt, (w, h) = str(im.format), im.size
    except Image.DecompressionBombError as e:
        raise InvalidImageError(f"image file {where} is larger than the limit of "
                                f"{MAX_IMAGE_PIXELS / 1e6:g} Mpx ({e})") from e
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError) as e:
        raise InvalidImageError(f"image file {where} is not a readable image (corrupt or not "
                                f"one of {', '.join(FORMATS)}): {str(e)[:120]}") from e
    if fmt not in FORMATS:
        raise InvalidImageError(f"image file {where} is {fmt}; readable formats: "
                                f"{', '.join(FORMATS)}")
    if w < 1 or h < 1 or w * h > MAX_IMAGE_PIXELS:
        raise InvalidImageError(f"image file {where} is {w}x{h} px: more than the limit of "
                                f"{MAX_IMAGE_PIXELS / 1e6:g} Mpx")
    return fmt, w, h


def read_image(path: str | Path) -> np.ndarray:
    """An image file as RGB uint8 (H, W, 3); InvalidImageError if it cannot be read, is larger
    than MAX_IMAGE_BYTES or MAX_IMAGE_PIXELS, or is not an image."""
    p = Path(path)
    data = read_bounded(p, MAX_IMAGE_BYTES, "image file", InvalidImageError)
    if not data:
        raise InvalidImageError(f"image file {p} is empty")
    _, w, h = image_header(data, str(p))
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.shape[:2] != (h, w):
        raise InvalidImageError(f"image file {p} is not a readable image (corrupt or not an "
                                "image format OpenCV decodes)")
    return np.ascontiguousarray(img[:, :, ::-1])
