"""Reading and writing images, raw frames and bursts.

Front doors: :func:`read_image`, :func:`write_image`, :func:`read_raw`, :func:`load_burst`
and :class:`Burst`. OpenImageIO and rawpy are imported only when a file is read.

Convention:
    Images are ``(C, H, W)``, bursts ``(N, C, H, W)`` (``Burst.to_batch()`` gives
    ``(1, N, C, H, W)``). 8/16-bit files are normalised to [0, 1]; EXR/HDR floats are
    returned as stored; raw mosaics are ``(1, H, W)`` normalised by black and white levels.
"""

from srtorch.io.burst import (
    DEFAULT_MAX_BYTES,
    Burst,
    describe_burst,
    load_burst,
    natural_key,
    read_exposure_table,
)
from srtorch.io.errors import ImageReadError, ImageWriteError, MissingFileError
from srtorch.io.image import (
    DEFAULT_MAX_PIXELS,
    IMAGE_EXTENSIONS,
    RAW_EXTENSIONS,
    ImageInfo,
    read_image,
    read_image_info,
    read_image_with_info,
    write_image,
)
from srtorch.io.raw import RawFrame, read_raw, read_raw_info

__all__ = [
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_PIXELS",
    "IMAGE_EXTENSIONS",
    "RAW_EXTENSIONS",
    "Burst",
    "ImageInfo",
    "ImageReadError",
    "ImageWriteError",
    "MissingFileError",
    "RawFrame",
    "describe_burst",
    "load_burst",
    "natural_key",
    "read_exposure_table",
    "read_image",
    "read_image_info",
    "read_image_with_info",
    "read_raw",
    "read_raw_info",
    "write_image",
]
