"""Disparity maps and images on disk: PFM (NaN kept, rows bottom to top as the format says) and 8-bit images."""

from __future__ import annotations

import contextlib
from pathlib import Path

import cv2
import numpy as np

from protocol.errors import UserError


class DisparityFileError(UserError):
    """An input image that cannot be read or an output path that cannot be written."""


def write_pfm(path, disp: np.ndarray) -> None:
    """Little-endian single-channel PFM ("Pf", scale -1), rows bottom to top as the format says; NaN kept.
    `path` is a file name or a binary file open for writing."""
    disp = np.asarray(disp, dtype="<f4")
    h, w = disp.shape
    with contextlib.nullcontext(path) if hasattr(path, "write") else open(path, "wb") as f:
        f.write(f"Pf\n{w} {h}\n-1.0\n".encode("ascii"))
        f.write(np.ascontiguousarray(disp[::-1]).tobytes())


def read_pfm(path: str | Path) -> np.ndarray:
    """A PFM file (gray "Pf" or colour "PF", either byte order) as float32, rows top to bottom."""
    data = Path(path).read_bytes()
    parts, pos = [], 0
    while len(parts) < 4:  # magic, width, height, scale: whitespace separated
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        if end == pos:
            raise DisparityFileError(f"{path}: not a PFM file (truncated header)")
        parts.append(data[pos:end].decode("ascii", "replace"))
        pos = end
    pos += 1  # the single whitespace after the scale
    magic, w, h, scale = parts
    if magic not in ("Pf", "PF"):
        raise DisparityFileError(f"{path}: not a PFM file (magic {magic!r})")
    try:
        w, h, scale = int(w), int(h), float(scale)
    except ValueError:
        raise DisparityFileError(f"{path}: not a PFM file (bad size or scale)") from None
    channels = 3 if magic == "PF" else 1
    dtype = "<f4" if scale < 0 else ">f4"
    n = w * h * channels
    if len(data) - pos < 4 * n:
        raise DisparityFileError(f"{path}: PFM data truncated ({len(data) - pos} bytes for {w}x{h}x{channels})")
    img = np.frombuffer(data, dtype, count=n, offset=pos).astype(np.float32)
    img = img.reshape((h, w, channels) if channels == 3 else (h, w))
    return img[::-1].copy()


def read_image(path: str | Path) -> np.ndarray:
    """An 8-bit image file as uint8 gray or BGR; one-line error if it is not one."""
    p = Path(path)
    if not p.is_file():
        raise DisparityFileError(f"{p}: no such file")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DisparityFileError(f"{p}: not an image OpenCV can read")
    if img.dtype != np.uint8:
        raise DisparityFileError(f"{p}: {img.dtype} pixels; 8-bit images only")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img
