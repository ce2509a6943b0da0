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


def _picture_pose(params: RobotParams, pose: ArrayLike | None) -> NDArray[np.float64]:
    """The pictures' pose: ``pose``, or 20 mm up, roll 8.6 deg, pitch -5.7 deg from home."""
    home = np.array(params.home_pose)
    return home + np.array([0.02, 0.15, -0.10]) if pose is None else np.asarray(pose, float)


def render_png(params: RobotParams, path: str | Path,
               pose: ArrayLike | None = None) -> None:
    """Picture of the robot (default: 20 mm up, roll 8.6 deg, pitch -5.7 deg) to a PNG file."""
    import imageio.v3 as iio

    iio.imwrite(Path(path), render_pose(params, _picture_pose(params, pose)), extension=".png")


def project(model: mujoco.MjModel, data: mujoco.MjData, camera: str,
            points: ArrayLike, width: int, height: int) -> NDArray[np.float64]:
    """Pixel coordinates (u right, v down) (N, 2) of world points [m] (N, 3) in the image of
    the fixed camera ``camera`` (MuJoCo's pinhole: the camera looks along its -z axis, its
    vertical field of view ``fovy``)."""
    cam = model.camera(camera)
    eye = data.cam_xpos[cam.id]
    rot = data.cam_xmat[cam.id].reshape(3, 3)   # columns: the camera's x, y, z in the world
    c = (np.atleast_2d(np.asarray(points, float)) - eye) @ rot
    focal = 0.5 * height / math.tan(math.radians(float(model.cam_fovy[cam.id])) / 2.0)
    return np.column_stack([0.5 * width + focal * c[:, 0] / -c[:, 2],
                            0.5 * height - focal * c[:, 1] / -c[:, 2]])


#: The paper's names of the three sliders' joints (legs 0, 1, 2).
SLIDER_NAMES = ("q1", "q6", "q8")


def labelled_picture(params: RobotParams, path: str | Path, pose: ArrayLike | None = None,
                     width: int = 1280, height: int = 960) -> Path:
    """The robot at ``pose`` (default as :func:`render_png`) with its frames and parts named:
    the base frame {B} (origin at the centre of the base plane, z up) and the platform frame
    {P}, each with its x, y, z axes (8 cm), every leg with its slider (the paper's joint
    name), rod and spherical joint; PNG at ``path`` with PDF and SVG beside it
    (:func:`prs3_env.figures.save`)."""
    from prs3_env import figures
    from prs3_env.sim.mjcf import PLATFORM_BODY

    plant = Plant(params)
    plant.reset(_picture_pose(params, pose))
    model, data = plant.model, plant.data
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera="front")
        image = renderer.render().copy()

    def at(points: ArrayLike) -> NDArray[np.float64]:
        return project(model, data, "front", points, width, height)

    platform = model.body(PLATFORM_BODY).id
    frames = {"B": (np.zeros(3), np.eye(3)),
              "P": (data.xpos[platform].copy(), data.xmat[platform].reshape(3, 3).copy())}
    axis_colours = (figures.OKABE_ITO["vermillion"], figures.OKABE_ITO["green"],
                    figures.OKABE_ITO["blue"])
    with figures.style():
        fig, ax = figures.subplots(figsize=(width / figures.DPI, height / figures.DPI))
        ax.imshow(image)
        ax.set_axis_off()
        for name, (origin, rot) in frames.items():
            o = at(origin)[0]
            for k, (axis_name, colour) in enumerate(zip("xyz", axis_colours, strict=True)):
                tip = at(origin + 0.08 * rot[:, k])[0]
                ax.annotate("", tip, o, arrowprops={"arrowstyle": "-|>", "color": colour,
                                                    "lw": 1.6})
                ax.text(*tip, f"{axis_name}$_{name}$", color=colour, fontsize=7,
                        ha="center", va="center", fontweight="bold")
            base = name == "B"
            ax.annotate(f"{{{name}}} {'base' if base else 'platform'} frame", o,
                        (o[0] - 0.17 * width, o[1] + 0.06 * height) if base
                        else (o[0], o[1] - 0.2 * height), ha="left" if base else "center",
                        fontsize=7, arrowprops={"arrowstyle": "-", "lw": 0.6})
        for i in range(3):
            carriage = data.xpos[model.body(f"carriage{i}").id]
            sphere = data.geom_xpos[model.geom(f"sphere{i}_ball").id]
            c, s = at(carriage)[0], at(sphere)[0]
            m = 0.5 * (c + s)
            side = 1.0 if c[0] > 0.5 * width else -1.0
            ax.annotate(f"leg {i}: slider {SLIDER_NAMES[i]} (prismatic)", c,
                        (c[0] + side * 0.12 * width, c[1] + 0.05 * height), fontsize=7,
                        ha="left" if side > 0 else "right",
                        arrowprops={"arrowstyle": "-", "lw": 0.6})
            ax.annotate(f"rod {i} (revolute at the slider)", m,
                        (m[0] + side * 0.14 * width, m[1] - 0.02 * height), fontsize=7,
                        ha="left" if side > 0 else "right",
                        arrowprops={"arrowstyle": "-", "lw": 0.6})
            ax.annotate(f"spherical joint {i}", s,
                        (s[0] + side * 0.1 * width, s[1] - 0.07 * height), fontsize=7,
                        ha="left" if side > 0 else "right",
                        arrowprops={"arrowstyle": "-", "lw": 0.6})
        return figures.save(fig, Path(path).with_suffix(".png"))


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
