"""The visual model renders offscreen and shows the robot (MUJOCO_GL=egl or osmesa)."""

from __future__ import annotations

import pytest

from prs3_env.sim.rendering import render_png, render_pose


@pytest.mark.render
def test_front_camera_shows_base_rods_and_platform(robot, tmp_path):
    image = render_pose(robot, [0.50, 0.15, -0.10], width=320, height=240)
    assert image.shape == (240, 320, 3)
    r, g, b = (image[..., k].astype(int) for k in range(3))
    platform_red = (r > 120) & (g < 70) & (b < 70)
    rod_orange = (r > 150) & (g > 80) & (g < 160) & (b < 80)
    carriage_blue = (b > 100) & (r < 80)
    # each part covers a visible patch of the 76,800-pixel frame
    assert platform_red.sum() > 500
    assert rod_orange.sum() > 100
    assert carriage_blue.sum() > 100
    # a picture file: PNG signature and the default 640 x 480 frame in its header
    path = tmp_path / "robot.png"
    render_png(robot, path)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert int.from_bytes(data[16:20], "big") == 640 and int.from_bytes(data[20:24], "big") == 480


@pytest.mark.render
def test_the_labelled_picture_points_at_the_parts_it_names(robot, tmp_path):
    """The labels' anchors are the parts' positions projected through the camera: each
    carriage centre lands on carriage blue, the platform frame's origin on platform red, the
    base frame's origin on the grey base plate; the picture is written as PNG, PDF and SVG."""
    import mujoco

    from prs3_env.sim.mjcf import PLATFORM_BODY
    from prs3_env.sim.plant import Plant
    from prs3_env.sim.rendering import _picture_pose, labelled_picture, project

    w, h = 640, 480
    plant = Plant(robot)
    plant.reset(_picture_pose(robot, None))
    with mujoco.Renderer(plant.model, h, w) as renderer:
        renderer.update_scene(plant.data, camera="front")
        image = renderer.render().astype(int)
    m, d = plant.model, plant.data

    def pixel(point):
        u, v = project(m, d, "front", point, w, h)[0]
        return image[int(round(v)), int(round(u))]

    for i in range(3):
        r, g, b = pixel(d.xpos[m.body(f"carriage{i}").id])
        assert b > 100 and r < 80, (i, r, g, b)            # carriage blue
    r, g, b = pixel(d.xpos[m.body(PLATFORM_BODY).id])
    assert r > 120 and g < 70 and b < 70, (r, g, b)          # platform red
    r, g, b = pixel([0.0, 0.0, 0.0])
    assert abs(r - g) < 25 and abs(g - b) < 25 and r < 140   # the grey base plate
    png = labelled_picture(robot, tmp_path / "robot.png")
    for suffix in (".png", ".pdf", ".svg"):
        assert png.with_suffix(suffix).stat().st_size > 20_000, suffix
