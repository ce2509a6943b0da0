"""Offscreen pictures of the robot (set ``MUJOCO_GL=egl`` or ``osmesa`` before importing mujoco
on a machine without a display)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import Plant


def free_camera_config(model: mujoco.MjModel, camera: str = "front") -> dict[str, Any]:
    """The free camera's settings (``lookat`` [m], ``distance`` [m], ``azimuth``,
    ``elevation`` [deg]) that show what the model's fixed camera ``camera`` shows: the
    environments' ``default_camera_config``, used by MuJoCo's viewer (``render_mode="human"``)
    and by the offscreen modes when no camera is named."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = model.camera(camera)
    eye = data.cam_xpos[cam.id].copy()
    target = data.xpos[int(cam.targetbodyid[0])].copy() if cam.targetbodyid[0] >= 0 else \
        eye - data.cam_xmat[cam.id].reshape(3, 3)[:, 2]
    view = target - eye
    distance = float(np.linalg.norm(view))
    return {"lookat": target, "distance": distance,
            "azimuth": math.degrees(math.atan2(view[1], view[0])),
            "elevation": math.degrees(math.asin(view[2] / distance))}


def render_pose(params: RobotParams, pose: ArrayLike, width: int = 640, height: int = 480,
                camera: str = "front") -> NDArray[np.uint8]:
    """RGB image (height, width, 3) of the robot assembled at a task pose (z [m], roll, pitch)."""
    plant = Plant(params)
    plant.reset(pose)
    with mujoco.Renderer(plant.model, height, width) as renderer:
        renderer.update_scene(plant.data, camera=camera)
        return renderer.render().copy()


def render_png(params: RobotParams, path: str | Path,
               pose: ArrayLike | None = None) -> None:
    """Picture of the robot (default: 20 mm up, roll 8.6 deg, pitch -5.7 deg) to a PNG file."""
    home = np.array(params.home_pose)
    x = home + np.array([0.02, 0.15, -0.10]) if pose is None else np.asarray(pose, float)
    import imageio.v3 as iio

    iio.imwrite(Path(path), render_pose(params, x), extension=".png")


def save_video(frames: list[NDArray[np.uint8]] | NDArray[np.uint8], path: str | Path,
               fps: float = 100.0) -> Path:
    """Write RGB frames (each (H, W, 3) uint8) as a video with imageio.

    ``.gif`` needs nothing more than the project's dependencies; ``.mp4`` needs the ffmpeg
    plugin (``pip install "prs3[video]"``, which brings ``imageio-ffmpeg``).
    """
    import imageio.v3 as iio

    path = Path(path)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 of shape (T, H, W, 3), got {frames.dtype} "
                         f"{frames.shape}")
    if path.suffix.lower() == ".gif":
        iio.imwrite(path, frames, duration=1000.0 / fps, loop=0)
    elif path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:
            raise RuntimeError("writing .mp4 needs imageio-ffmpeg: pip install 'prs3[video]' "
                               "(or save a .gif)") from exc
        iio.imwrite(path, frames, fps=fps, codec="libx264")
    else:
        raise ValueError(f"video path must end in .gif or .mp4, got {path.name!r}")
    return path


def record_episode(env, policy, path: str | Path, seconds: float | None = None,
                   every: int = 4, seed: int | None = 0) -> Path:
    """Run ``policy`` (an object with ``predict(obs) -> (action, state)`` or a callable
    ``obs -> action``) on an environment made with ``render_mode="rgb_array"`` and save every
    ``every``-th frame as a video (frame rate = 1 / (every * dt))."""
    if env.unwrapped.render_mode != "rgb_array":
        raise ValueError("record_episode needs an environment made with render_mode='rgb_array'")
    act = policy.predict if hasattr(policy, "predict") else None
    obs, _ = env.reset(seed=seed)
    dt = env.unwrapped.dt
    steps = None if seconds is None else round(seconds / dt)
    frames, k = [env.render()], 0
    while steps is None or k < steps:
        action = act(obs)[0] if act is not None else policy(obs)
        obs, _, terminated, truncated, _ = env.step(action)
        k += 1
        if k % every == 0:
            frames.append(env.render())
        if terminated or truncated:
            break
    return save_video(frames, path, fps=1.0 / (every * dt))
