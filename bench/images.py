"""Image loading and the explicit resize policy applied before any transform."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from bench.config import ConfigError


class ImageError(ValueError):
    """An image file is missing, unreadable or not what the harness can use."""


@dataclass(frozen=True)
class ResizePolicy:
    """How images are resized before any transform.

    Exactly one of ``size`` (``(H, W)``) or ``height`` (keep aspect ratio), or neither
    (native size). ``width_multiple`` rounds a height-derived width down.
    """

    size: tuple[int, int] | None = None
    height: int | None = None
    width_multiple: int = 1

    @classmethod
    def from_record(cls, record: dict) -> ResizePolicy:
        """The policy as a run records it (``[dataset.resize]`` of ``config.toml``, a worker's
        job): unset fields missing (TOML has no None) or, in run folders of 0.2, ``"none"``."""
        stored = {k: v for k, v in record.items() if v is not None and v != "none"}
        return cls(**{k: (tuple(v) if k == "size" and v else v) for k, v in stored.items()})

    @classmethod
    def parse(cls, resize: str | None = None, height: int | None = None, width_multiple: int = 1, where: str = "resize") -> ResizePolicy:
        if resize is not None and height is not None:
            raise ConfigError(f"{where}: give either resize = 'HxW' or height = H, not both")
        size = None
        if resize is not None:
            m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(resize))
            if not m:
                raise ConfigError(f"{where}: expected 'HxW' such as '192x640', got {resize!r}")
            size = (int(m.group(1)), int(m.group(2)))
            if min(size) <= 0:
                raise ConfigError(f"{where}: height and width must be positive, got {resize!r}")
        if height is not None and int(height) <= 0:
            raise ConfigError(f"{where}: height must be a positive integer, got {height!r}")
        return cls(size, int(height) if height is not None else None, int(width_multiple))

    @property
    def active(self) -> bool:
        return self.size is not None or self.height is not None

    def target(self, h: int, w: int) -> tuple[int, int]:
        """Output ``(H, W)`` for an input of ``(h, w)``."""
        if self.size is not None:
            return self.size
        if self.height is not None:
            new_w = max(1, round(w * self.height / h))
            new_w = max(self.width_multiple, new_w - new_w % self.width_multiple)
            return (self.height, new_w)
        return (h, w)

    def describe(self) -> str:
        if self.size:
            return f"{self.size[0]}x{self.size[1]}"
        if self.height:
            return f"height {self.height}" + (f", width multiple of {self.width_multiple}" if self.width_multiple > 1 else "")
        return "native"

    def as_dict(self) -> dict:
        return {"size": list(self.size) if self.size else None, "height": self.height, "width_multiple": self.width_multiple}


def read_rgb(path: str | Path, bayer: str | None = None) -> np.ndarray:
    """Read an image file as ``(H, W, 3)`` uint8 RGB.

    Raises:
        ImageError: the file is missing, cannot be decoded, is 16-bit, or is
            single-channel (unless ``bayer`` names the mosaic pattern to demosaic,
            e.g. ``"GBRG"`` for Oxford RobotCar).
    """
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: image file not found")
    data = np.fromfile(str(path), np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise ImageError(f"{path}: cannot decode the image (corrupt or not an image file); re-export it as PNG or JPEG")
    if img.dtype != np.uint8:
        raise ImageError(
            f"{path}: {img.dtype} image ({img.dtype.itemsize * 8}-bit); the harness expects 8-bit RGB. "
            "Convert it (e.g. scale 16-bit by 1/257) or, for depth maps, do not use it as an image"
        )
    if img.ndim == 2:
        if bayer:
            code = _bayer_code(bayer)
            if code is None:
                raise ImageError(f"{path}: unknown Bayer pattern {bayer!r}; expected e.g. GBRG, RGGB, BGGR, GRBG")
            return cv2.cvtColor(img, code)
        raise ImageError(
            f"{path}: single-channel (gray) image; RGB transforms need colour input. "
            "Use a colour image, or set the dataset's bayer pattern if it is a raw mosaic"
        )
    rgb = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return apply_orientation(rgb, exif_orientation(path))


#: EXIF orientation -> how to turn the stored pixels into the image a viewer shows
#: (the same as Pillow's ``ImageOps.exif_transpose``, checked in the tests).
_ORIENT = {
    2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
    5: lambda a: a.transpose(1, 0, 2), 6: lambda a: np.rot90(a, -1), 7: lambda a: np.rot90(a, 2).transpose(1, 0, 2),
    8: lambda a: np.rot90(a, 1),
}


def exif_orientation(path: str | Path) -> int:
    """The EXIF orientation tag of an image file (1, upright, when it has none): a phone
    photo is often stored sideways with a tag saying how to turn it. Reads the header only."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            value = im.getexif().get(0x0112, 1)  # Orientation
    except Exception:  # noqa: BLE001 - no readable EXIF (or a format Pillow lacks): stored upright
        return 1
    return int(value) if value in range(1, 9) else 1


def apply_orientation(rgb: np.ndarray, orientation: int) -> np.ndarray:
    """``rgb`` turned as EXIF ``orientation`` (1-8) says, contiguous."""
    turn = _ORIENT.get(orientation)
    return rgb if turn is None else np.ascontiguousarray(turn(rgb))


def _bayer_code(pattern: str) -> int | None:
    """OpenCV conversion code for a mosaic named by its top-left 2x2 block, row-major.

    OpenCV names a pattern by the second row's second and third pixels, so "GBRG"
    (row 0: G B, row 1: R G) is OpenCV's "GR" (checked on a synthetic mosaic in the tests).
    """
    p = pattern.upper()
    if len(p) != 4 or sorted(p) != ["B", "G", "G", "R"]:
        return None
    return getattr(cv2, f"COLOR_Bayer{p[3]}{p[2]}2RGB", None)


def resize_rgb(img: np.ndarray, policy: ResizePolicy) -> np.ndarray:
    """Resize ``(H, W, 3)`` per ``policy`` (area interpolation when shrinking)."""
    h, w = img.shape[:2]
    th, tw = policy.target(h, w)
    if (th, tw) == (h, w):
        return img
    interp = cv2.INTER_AREA if th < h else cv2.INTER_LINEAR
    return cv2.resize(img, (tw, th), interpolation=interp)
