"""Each formula of the sensor model and of a run's length has one home: a syntax check of every
module of the kit finds where each is written, and fails if a second copy appears.

The formulas and how each is recognised in the syntax tree:

* the encoder count, ``floor(x + guard)`` (a floor of a sum with a small guard constant, or
  the guard's name): only in :func:`prs3_env.robot.sensors.count_of`, and the whole periods
  of a duration, the same shape, only in :func:`prs3_env.references.base.periods_in`;
* the position of a count, ``(n + 0.5) * resolution``: only in
  :func:`prs3_env.robot.sensors.centre_of`;
* the DAC's code, ``rint(volts / lsb)`` or ``round(volts / lsb)``: only in
  :func:`prs3_env.robot.sensors.dac_step`;
* the tracking reward's kernel ``x / (1 + x)``: only in
  :func:`prs3_env.envs.kernel.reward_terms`;
* residual RL's command, a baseline's volts plus ``to_volts`` of the learned action: only in
  :func:`agents.policy.residual_volts` (training's wrapper, the batched vector environment and
  a trained agent call it);
* the kinematics (:mod:`prs3_env.robot.kinematics.motion`, compiled): the parasitic yaw
  ``atan2(sin pitch sin roll, cos pitch + cos roll)`` only in ``parasitic_yaw_of``; a rod's
  reach ``l^2 - w^2`` only in ``reach_of`` (the dynamics kernel takes its frame, velocity map
  and velocity-product motion from there); the generic one-pose-or-many helpers that wrote the
  rates a second time, and the dynamics kernel's own set-up and leg solves, are gone.

A second test checks the homes behave as the formulas say, so that the check is not met by
a home that computes something else.
"""

from __future__ import annotations

import ast
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from prs3_env.references import periods_in
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("prs3_env", "baselines", "agents", "hw_bridge", "experiments")
GUARD_NAMES = {"_COUNT_GUARD", "PERIOD_GUARD"}


def _name(node: ast.AST) -> str:
    """The last name of a Name or Attribute (``params.dac_lsb`` -> ``dac_lsb``), else ''."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return ""


def _small_constant(node: ast.AST) -> bool:
    return (isinstance(node, ast.Constant) and isinstance(node.value, float)
            and 0.0 < node.value <= 1e-6)


def floor_with_guard(node: ast.AST) -> bool:
    """``floor(a + guard)``: a floor of a sum one of whose terms is a small constant or a
    guard's name."""
    if not (isinstance(node, ast.Call) and _name(node.func) == "floor" and node.args):
        return False
    arg = node.args[0]
    return (isinstance(arg, ast.BinOp) and isinstance(arg.op, ast.Add)
            and any(_small_constant(t) or _name(t) in GUARD_NAMES
                    for t in (arg.left, arg.right)))


def count_centre(node: ast.AST) -> bool:
    """``(n + 0.5) * resolution``."""
    if not (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult)):
        return False
    sides = (node.left, node.right)
    half = any(isinstance(s, ast.BinOp) and isinstance(s.op, ast.Add)
               and any(isinstance(t, ast.Constant) and t.value == 0.5 for t in (s.left, s.right))
               for s in sides)
    return half and any("resolution" in _name(s) for s in sides)


def dac_rounding(node: ast.AST) -> bool:
    """``rint(v / lsb)`` or ``round(v / lsb)``."""
    if not (isinstance(node, ast.Call) and _name(node.func) in ("rint", "round") and node.args):
        return False
    arg = node.args[0]
    return (isinstance(arg, ast.BinOp) and isinstance(arg.op, ast.Div)
            and "lsb" in _name(arg.right))


def reward_kernel(node: ast.AST) -> bool:
    """``x / (1 + x)``."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div)
            and isinstance(node.right, ast.BinOp) and isinstance(node.right.op, ast.Add)
            and isinstance(node.right.left, ast.Constant) and node.right.left.value == 1.0
            and ast.dump(node.left) == ast.dump(node.right.right))


def residual_sum(node: ast.AST) -> bool:
    """``base + to_volts(a, bound)``: a sum with a learned correction in volts."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add)
            and any(isinstance(t, ast.Call) and _name(t.func) == "to_volts"
                    for t in (node.left, node.right)))


def parasitic_yaw(node: ast.AST) -> bool:
    """``atan2(a, b + c)`` (``arctan2`` too): the yaw the leg planes force."""
    return (isinstance(node, ast.Call) and _name(node.func) in ("atan2", "arctan2")
            and len(node.args) == 2 and isinstance(node.args[1], ast.BinOp)
            and isinstance(node.args[1].op, ast.Add))


def rod_reach(node: ast.AST) -> bool:
    """``... - w * w``: a rod's reach at its sphere's offset w from the guide."""
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub)
            and isinstance(node.right, ast.BinOp) and isinstance(node.right.op, ast.Mult)
            and _name(node.right.left) == _name(node.right.right) == "w")


FORMULAS: dict[str, tuple[Callable[[ast.AST], bool], set[str]]] = {
    "a floor with a guard (an encoder count, a run's periods)":
        (floor_with_guard, {"prs3_env/robot/sensors.py:count_of",
                            "prs3_env/references/base.py:periods_in"}),
    "the position of an encoder count": (count_centre, {"prs3_env/robot/sensors.py:centre_of"}),
    "the DAC's rounding to a code": (dac_rounding, {"prs3_env/robot/sensors.py:dac_step"}),
    "the tracking reward's kernel": (reward_kernel, {"prs3_env/envs/kernel.py:reward_terms"}),
    "residual RL's baseline plus correction":
        (residual_sum, {"agents/policy.py:residual_volts"}),
    "the parasitic yaw": (parasitic_yaw, {"prs3_env/robot/kinematics/motion.py:parasitic_yaw_of"}),
    "a rod's reach": (rod_reach, {"prs3_env/robot/kinematics/motion.py:reach_of"}),
}

#: The second copies of the kinematics that are gone (module, name), and a module that is gone.
GONE = (("prs3_env/robot/kinematics/geometry.py", "platform_frame"),
        ("prs3_env/robot/kinematics/geometry.py", "rotation_entries"),
        ("prs3_env/robot/kinematics/geometry.py", "sphere_points"),
        ("prs3_env/robot/kinematics/rates.py", "_rate_setup"),
        ("prs3_env/robot/kinematics/rates.py", "_motion"),
        ("prs3_env/robot/kinematics/rates.py", "_velocity_map"),
        ("prs3_env/robot/kinematics/trajectory.py", "_motion"),
        ("prs3_env/robot/kinematics/trajectory.py", "_row"),
        ("prs3_env/robot/dynamics/kernel.py", "_setup"),
        ("prs3_env/robot/dynamics/kernel.py", "_solve_legs"))


@cache
def trees() -> tuple[tuple[str, ast.Module], ...]:
    """Every module of the kit, parsed once: (path from the repository's root, syntax tree)."""
    out = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            out.append((rel, ast.parse(path.read_text(), filename=rel)))
    return tuple(out)


def where(pattern: Callable[[ast.AST], bool]) -> set[str]:
    """``path:function`` of every function of the kit that contains ``pattern`` (``path:`` for
    module level)."""
    found: set[str] = set()
    for rel, tree in trees():
        stack: list[tuple[ast.AST, str]] = [(tree, "")]
        while stack:
            node, function = stack.pop()
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                function = node.name
            if pattern(node):
                found.add(f"{rel}:{function}")
            stack.extend((child, function) for child in ast.iter_child_nodes(node))
    return found


@pytest.mark.parametrize("formula", sorted(FORMULAS))
def test_each_formula_is_written_once(formula):
    pattern, homes = FORMULAS[formula]
    assert where(pattern) == homes, (
        f"{formula}: written in {sorted(where(pattern) - homes)} besides its home "
        f"{sorted(homes)}; call the home instead")


def test_the_second_copies_of_the_kinematics_are_gone():
    defined = {(rel, n.name) for rel, tree in trees() for n in ast.walk(tree)
               if isinstance(n, ast.FunctionDef)}
    assert sorted(set(GONE) & defined) == []
    assert not (ROOT / "prs3_env/robot/kinematics/_backend.py").exists()


def test_the_recogniser_finds_a_second_copy():
    """Each recogniser matches the copies that were there before they were made one."""
    copies = {floor_with_guard: "int(np.floor(x + 1e-9))",
              count_centre: "off + (n.astype(np.float64) + 0.5) * params.encoder_resolution",
              dac_rounding: "round(x / lsb)",
              reward_kernel: "x / (1.0 + x)",
              residual_sum: "base + to_volts(action, bound)",
              parasitic_yaw: "m.atan2(m.sin(pitch) * m.sin(roll), m.cos(pitch) + m.cos(roll))",
              rod_reach: "disc = l2 - w * w"}
    for pattern, text in copies.items():
        assert any(pattern(n) for n in ast.walk(ast.parse(text))), text


def test_the_homes_compute_their_formulas():
    """The single homes against the formulas written out here in numpy: counts, positions and
    DAC codes of the bundled robot, and the periods of durations on and off a period."""
    p = RobotParams.default()
    res = p.encoder_resolution
    rng = np.random.default_rng(7)
    q = rng.uniform(-0.1, 0.3, (50, 3))
    off = np.array([0.01, -0.02, 0.0])
    counts = sensors.position_to_counts(p, q, off)
    np.testing.assert_array_equal(counts, np.floor((q - off) / res + 1e-9))
    # an exact multiple of the resolution is its own count despite rounding
    assert sensors.position_to_counts(p, off + 3 * res, off).tolist() == [3, 3, 3]
    np.testing.assert_array_equal(sensors.counts_to_position(p, counts, off),
                                  off + (counts + 0.5) * res)
    read = sensors.encoder_reading(p, q, off)
    assert np.abs(read - q).max() <= res / 2 + 1e-15
    volts = np.concatenate([rng.uniform(-12.0, 12.0, 200), [0.5 * p.dac_lsb, -1e300, 1e300]])
    codes = sensors.volts_to_dac_code(p, volts)
    zero = 1 << (p.dac_bits - 1)
    expect = np.clip(np.rint(np.clip(volts, -20, 20) / p.dac_lsb) + zero, 0, 2 * zero - 1)
    np.testing.assert_array_equal(codes, expect)
    np.testing.assert_array_equal(sensors.dac_output(p, volts), (expect - zero) * p.dac_lsb)
    # half a step rounds to even: code 0x800, 0 V
    assert codes[-3] == zero and sensors.dac_output(p, volts[-3:-2])[0] == 0.0
    assert periods_in(3.0, 0.01) == 300 and periods_in(3.004, 0.01) == 300
    assert periods_in(0.3, 0.1) == 3  # 0.3 / 0.1 is 2.9999999999999996 in floating point


def test_the_kinematics_homes_compute_their_formulas():
    """The compiled kinematics against the formulas written out here in numpy: the parasitic
    yaw (eq. 7), the slider positions of the corrected eqs. 8-10, and the conditioning as the
    ratio of the extreme singular values of ``J diag(1, 1/h, 1/h)`` (numpy's SVD)."""
    from prs3_env.robot import kinematics as kin

    p = RobotParams.default()
    rng = np.random.default_rng(11)
    pose = np.array(p.home_pose) + rng.uniform(-1, 1, (200, 3)) * [0.03, 0.2, 0.2]
    roll, pitch = pose[:, 1], pose[:, 2]
    yaw = np.arctan2(np.sin(pitch) * np.sin(roll), np.cos(pitch) + np.cos(roll))
    np.testing.assert_allclose(kin.parasitic_yaw(roll, pitch), yaw, rtol=0, atol=1e-15)
    fp = kin.full_pose(p, pose)
    u, _ = kin.leg_frames(p)
    spheres = fp.position[:, None, :] + p.platform_radius * np.einsum("nij,kj->nki",
                                                                       fp.rotation, u)
    w = np.einsum("nkj,kj->nk", spheres, u) - p.base_radius
    q = spheres[:, :, 2] - np.sqrt(p.rod_length ** 2 - w * w)
    np.testing.assert_allclose(kin.inverse(p, pose, check_stroke=False), q, rtol=0, atol=1e-14)
    hinv = 1.0 / p.platform_radius
    sv = np.linalg.svd(kin.jacobian(p, pose) * [1.0, hinv, hinv], compute_uv=False)
    ev = kin.evaluate_workspace(p, pose)
    np.testing.assert_allclose(ev.conditioning, sv[:, -1] / sv[:, 0], rtol=1e-12)
