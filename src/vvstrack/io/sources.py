"""Image sources: a still image, a folder of images, a video file; each frame with its timestamp.

Timestamps: a folder's ``timestamps.csv`` (columns ``file,t``) when present, a video's own frame rate,
else ``index / fps`` with the ``fps`` the caller gives (the command line's ``--fps``).
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..exceptions import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")


@dataclass(frozen=True)
class Frame:
    """One image of a source.

    Attributes:
        t: timestamp [s].
        image: (H, W) or (H, W, 3) BGR uint8.
        name: where it came from (file name, or ``video.mp4#12``).
    """

    t: float
    image: np.ndarray
    name: str


def _natural_key(path: Path) -> list[object]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(path, "image", "cannot be decoded (corrupt or not an image)")
    return image


def _folder_timestamps(folder: Path, files: list[Path]) -> dict[str, float] | None:
    path = folder / "timestamps.csv"
    if not path.exists():
        return None
    stamps: dict[str, float] = {}
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames is None or not {"file", "t"} <= set(reader.fieldnames):
            raise InputError(path, "header", "expected columns 'file' and 't'")
        for line, row in enumerate(reader, start=2):
            try:
                stamps[row["file"]] = float(row["t"])
            except (TypeError, ValueError):
                raise InputError(path, f"line {line}, column t", f"{row['t']!r} is not a number") from None
    missing = [f.name for f in files if f.name not in stamps]
    if missing:
        raise InputError(path, "file", f"no timestamp for {missing[0]} ({len(missing)} images without one)")
    return stamps


class FrameSource:
    """Frames of an image, an image folder or a video, in order, with timestamps.

    Args:
        path: the input.
        fps: frames per second when the input carries no timestamps.

    Raises:
        InputError: the input does not exist, holds no image, or cannot be read.
    """

    def __init__(self, path: str | Path, fps: float = 30.0) -> None:
        if not (fps > 0 and math.isfinite(fps)):
            raise InputError("argument", "--fps", f"must be positive, got {fps}")
        self.path = Path(path)
        self.fps = float(fps)
        if not self.path.exists():
            raise InputError(self.path, "--input", "does not exist")
        if self.path.is_dir():
            self.files = sorted(
                (f for f in self.path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key
            )
            if not self.files:
                raise InputError(self.path, "--input", f"no image files ({', '.join(IMAGE_SUFFIXES)}) in the folder")
            self.timestamps = _folder_timestamps(self.path, self.files)
            self.kind = "folder"
        elif self.path.suffix.lower() in IMAGE_SUFFIXES:
            self.files = [self.path]
            self.timestamps = None
            self.kind = "image"
        else:
            capture = cv2.VideoCapture(str(self.path))
            if not capture.isOpened():
                raise InputError(self.path, "--input", "not an image, an image folder or a video OpenCV can open")
            capture.release()
            self.files = []
            self.timestamps = None
            self.kind = "video"

    def __len__(self) -> int:
        """Number of frames (a video's count is the container's estimate)."""
        if self.kind != "video":
            return len(self.files)
        capture = cv2.VideoCapture(str(self.path))
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        capture.release()
        return max(count, 0)

    def __iter__(self) -> Iterator[Frame]:
        if self.kind != "video":
            for index, path in enumerate(self.files):
                t = self.timestamps[path.name] if self.timestamps is not None else index / self.fps
                yield Frame(t, _read_image(path), path.name)
            return
        capture = cv2.VideoCapture(str(self.path))
        rate = capture.get(cv2.CAP_PROP_FPS)
        rate = rate if rate and math.isfinite(rate) and 0 < rate < 1000 else self.fps
        expected = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        index = 0
        try:
            while True:
                ok, image = capture.read()
                if not ok:
                    break
                yield Frame(index / rate, image, f"{self.path.name}#{index}")
                index += 1
        finally:
            capture.release()
        if index == 0:
            raise InputError(self.path, "video", "no frame could be decoded")
        if expected > 0 and index < expected - 1:
            raise InputError(self.path, "video", f"stopped at frame {index} of {expected}: truncated or corrupt")
