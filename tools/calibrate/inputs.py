"""What `hricell calibrate` reads: image folders and recordings of a board, intrinsics
and robot files, and tables of point pairs."""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import msgspec
import numpy as np
from numpy.typing import NDArray

from bus.calibration_file import read_calibration
from bus.errors import CalibrationError
from sensors.pinhole import Intrinsics

if TYPE_CHECKING:
    from kinematics.model import ArmModel

__all__ = [
    "IMAGE_SUFFIXES",
    "images_from_folder",
    "images_from_mcap",
    "load_arm",
    "load_intrinsics",
    "read_points",
]

Array = NDArray[np.float64]
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def images_from_folder(folder: Path) -> Iterator[tuple[str, NDArray[np.uint8] | None]]:
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder of images")
    files = sorted(f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    for f in files:
        yield f.name, cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)


def images_from_mcap(
    path: Path, key: str, every: int
) -> Iterator[tuple[str, NDArray[np.uint8] | None]]:
    """Grey images from a recording's ``foxglove.RawImage`` channels (mono8, rgb8, bgr8)."""
    from bus import Codec
    from bus.mcap_reader import RecordingReader
    from bus.messages import RawImage

    codec = Codec()
    reader = RecordingReader(path, [key] if key else [])
    n = 0
    for m in reader.messages():
        if m.schema != RawImage.SCHEMA or not (key or m.key.endswith(("/rgb", "/ir"))):
            continue
        n += 1
        if (n - 1) % max(every, 1):
            continue
        img = codec.decode(m.data, RawImage, m.encoding)
        name = f"{m.key}@{img.stamp_ns}"
        shape = {
            "mono8": (img.height, img.width),
            "rgb8": (img.height, img.width, 3),
            "bgr8": (img.height, img.width, 3),
        }.get(img.encoding)
        if shape is None:
            yield name, None
            continue
        pixels = np.frombuffer(img.data, np.uint8).reshape(img.height, img.step)[
            :, : int(np.prod(shape[1:]))
        ]
        pixels = pixels.reshape(shape)
        if img.encoding == "rgb8":
            pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2GRAY)
        elif img.encoding == "bgr8":
            pixels = cv2.cvtColor(pixels, cv2.COLOR_BGR2GRAY)
        yield name, np.ascontiguousarray(pixels)
    if reader.damage:
        print(f"  warning: recording damaged ({reader.damage}); used the frames before it")
    if n == 0:
        raise CalibrationError(f"{path}: no image messages{f' on {key}' if key else ''}")


def load_intrinsics(path: Path | None) -> Intrinsics | None:
    """The intrinsics of an ``intrinsics`` calibration file (None without a path)."""
    if path is None:
        return None
    r = read_calibration(path, "intrinsics")
    try:
        w, h = r["image_size"]
        return Intrinsics(
            width=w,
            height=h,
            fx=r["fx"],
            fy=r["fy"],
            cx=r["cx"],
            cy=r["cy"],
            dist=tuple((list(r["dist"]) + [0.0] * 5)[:5]),
        )
    except (KeyError, TypeError, ValueError, msgspec.ValidationError) as exc:
        raise CalibrationError(f"{path}:result: not an intrinsics result ({exc})") from None


def load_arm(path: Path) -> ArmModel:
    from kinematics import ArmModel, load_robot_config

    if not path.is_file():
        raise CalibrationError(f"{path}: no such robot config (see configs/robots/)")
    return ArmModel.from_config(load_robot_config(path))


def read_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    cols = ("cam_x_m", "cam_y_m", "cam_z_m", "base_x_m", "base_y_m", "base_z_m")
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in cols if c not in (reader.fieldnames or [])]
            if missing:
                raise CalibrationError(f"{path}:1: missing columns {', '.join(missing)}")
            rows = []
            for line, row in enumerate(reader, start=2):
                try:
                    rows.append([float(row[c]) for c in cols])
                except (TypeError, ValueError):
                    raise CalibrationError(f"{path}:{line}: a value is not a number") from None
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    a = np.array(rows).reshape(-1, 6)
    return a[:, :3], a[:, 3:]


def disparity_pairs_from_csv(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(raw disparities, distances m) of a CSV of ``disparity, distance_m`` rows (a
    header row of names is skipped).

    Raises:
        CalibrationError: A row that is not two numbers (``file:line: problem``).
    """
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file")
    d, z = [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        cells = [c.strip() for c in line.split(",")]
        if not line.strip() or (n == 1 and not cells[0].replace(".", "").isdigit()):
            continue
        try:
            a, b = (float(c) for c in cells)
        except ValueError:
            raise CalibrationError(f"{path}:{n}: {line!r} is not 'disparity, distance_m'") from None
        d.append(a)
        z.append(b)
    return np.asarray(d), np.asarray(z)


def disparity_pairs_from_planes(folder: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(raw disparities, distances m) of a folder of 16-bit raw disparity images of a
    plane, each named by its distance (``1.250.png``): the 10 %-trimmed mean of the valid
    values (below 2047) of each image's central fifth (a mean, not a median: the
    sensor's noise dithers its integer steps, so the mean recovers the disparity below
    one step, about 4 cm at 4 m).

    Raises:
        CalibrationError: No such folder, an image not 16-bit, a name that is not a
            distance, or an image with no valid value in its centre.
    """
    from scipy.stats import trim_mean

    if not folder.is_dir():
        raise CalibrationError(f"{folder}: no such folder")
    d, z = [], []
    for path in sorted(folder.glob("*.png")):
        try:
            dist = float(path.stem)
        except ValueError:
            raise CalibrationError(f"{path}: the name is not a distance in metres") from None
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise CalibrationError(f"{path}: not a 16-bit single-channel PNG")
        h, w = img.shape
        centre = img[2 * h // 5 : 3 * h // 5, 2 * w // 5 : 3 * w // 5].astype(float)
        valid = centre[centre < 2047]
        if not len(valid):
            raise CalibrationError(f"{path}: no valid disparity in the image's centre")
        d.append(float(trim_mean(valid, 0.1)))
        z.append(dist)
    if not d:
        raise CalibrationError(f"{folder}: no .png images")
    return np.asarray(d), np.asarray(z)
