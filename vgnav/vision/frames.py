"""Frame sources: the one interface real (on disk) and simulated (in memory) camera frames share.

A :class:`FrameSource` is a sequence of frames with their stamps, the camera model
and its mount. :class:`DiskFrames` reads a flight's ``mav0/cam0`` images with
OpenCV; :class:`vgnav.sim.camera_sim.RenderedFrames` renders simulated ones in
memory and returns exactly what was written to disk.

Images: gray ``(H, W) uint8`` for front-ends, BGR ``(H, W, 3) uint8`` for display.
A colour file is converted with ``cv2.cvtColor(..., COLOR_BGR2GRAY)``; a gray file
is expanded to three equal channels for ``color``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from vgnav.errors import VgnavError
from vgnav.flight import CameraData
from vgnav.vision.camera import PinholeCamera

__all__ = ["DiskFrames", "FrameSource"]


@runtime_checkable
class FrameSource(Protocol):
    """Camera frames in time order.

    Attributes:
        stamps_ns: (N,) int64 capture stamps [ns].
        camera: intrinsics, distortion and culling planes.
        body_T_cam: (4, 4) pose of the camera (OpenCV axes) in the body frame.
    """

    stamps_ns: np.ndarray
    camera: PinholeCamera
    body_T_cam: np.ndarray

    def __len__(self) -> int: ...

    def gray(self, i: int) -> np.ndarray:
        """Frame ``i`` as (H, W) uint8."""
        ...

    def color(self, i: int) -> np.ndarray:
        """Frame ``i`` as (H, W, 3) uint8 BGR."""
        ...


class DiskFrames:
    """The cam0 images of a flight directory, read on demand.

    Args:
        camera_data: ``flight.cam0`` (stamps, file names, image folder, calibration).
        near, far: culling planes of the camera model [m].
    """

    def __init__(self, camera_data: CameraData, near: float = 1.0, far: float = 4000.0) -> None:
        self.data = camera_data
        self.stamps_ns = np.asarray(camera_data.stamps_ns, np.int64)
        self.camera = PinholeCamera.from_info(camera_data.info, near=near, far=far)
        self.body_T_cam = np.asarray(camera_data.info.body_T_cam, float)
        if len(camera_data.filenames) != self.stamps_ns.shape[0]:
            raise VgnavError(f"{camera_data.image_dir}: {len(camera_data.filenames)} file names for "
                             f"{self.stamps_ns.shape[0]} stamps")

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    def image_path(self, i: int) -> Path:
        """File of frame ``i``."""
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range (0..{len(self) - 1})")
        return Path(self.data.image_dir) / self.data.filenames[i]

    def _read(self, i: int) -> np.ndarray:
        path = self.image_path(i)
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            why = "missing" if not path.is_file() else "not a readable image"
            raise VgnavError(f"{path}: cam0 frame {i} is {why}")
        if img.dtype != np.uint8:
            raise VgnavError(f"{path}: cam0 frame {i} has {img.dtype} pixels; expected 8-bit (mono8 or BGR8)")
        if img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
            raise VgnavError(f"{path}: cam0 frame {i} has shape {img.shape}; expected gray or BGR")
        w, h = self.camera.width, self.camera.height
        if img.shape[:2] != (h, w):
            raise VgnavError(f"{path}: cam0 frame {i} is {img.shape[1]}x{img.shape[0]} px; "
                             f"cam0/sensor.yaml says {w}x{h}")
        return img

    def gray(self, i: int) -> np.ndarray:
        img = self._read(i)
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)

    def color(self, i: int) -> np.ndarray:
        img = self._read(i)
        return img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
