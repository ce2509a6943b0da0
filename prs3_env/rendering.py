"""Offscreen pictures of the robot (set ``MUJOCO_GL=egl`` or ``osmesa`` before importing mujoco
on a machine without a display)."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.params import RobotParams
from prs3_env.plant import Plant


def render_pose(params: RobotParams, pose: ArrayLike, width: int = 640, height: int = 480,
                camera: str = "front") -> NDArray[np.uint8]:
    """RGB image (height, width, 3) of the robot assembled at a task pose (z [m], roll, pitch)."""
    plant = Plant(params)
    plant.reset(pose)
    with mujoco.Renderer(plant.model, height, width) as renderer:
        renderer.update_scene(plant.data, camera=camera)
        return renderer.render().copy()


def write_png(image: NDArray[np.uint8], path: str | Path) -> None:
    """Write an RGB uint8 image as a PNG file (no imaging library needed)."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[row].tobytes() for row in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(
            ">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n"
                           + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                           + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def render_png(params: RobotParams, path: str | Path,
               pose: ArrayLike | None = None) -> None:
    """Picture of the robot (default: 20 mm up, roll 8.6 deg, pitch -5.7 deg) to a PNG file."""
    home = np.array(params.home_pose)
    x = home + np.array([0.02, 0.15, -0.10]) if pose is None else np.asarray(pose, float)
    write_png(render_pose(params, x), path)
