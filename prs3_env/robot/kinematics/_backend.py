"""Arithmetic shared by the one-pose and many-pose paths of the kinematics.

Every formula of :mod:`prs3_env.robot.kinematics` is written once against a small "backend":
``MATH`` works on plain floats (one pose, a few microseconds: no array allocation) and
``NUMPY`` on arrays of shape (N,) (many poses, vectorised). The 3-vector helpers take tuples
whose entries are floats or such arrays.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

MATH = SimpleNamespace(cos=math.cos, sin=math.sin, sqrt=math.sqrt, atan2=math.atan2,
                       absmax=abs)
NUMPY = SimpleNamespace(cos=np.cos, sin=np.sin, sqrt=np.sqrt, atan2=np.arctan2,
                        absmax=lambda x: float(np.max(np.abs(x))))


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def axpy(*terms):
    """Sum of scalar * vector terms, given as (scalar, vector) pairs."""
    x = y = z = 0.0
    for coef, vec in terms:
        x = x + coef * vec[0]
        y = y + coef * vec[1]
        z = z + coef * vec[2]
    return (x, y, z)


def vadd(a, b, c=None):
    if c is None:
        return (a[0] + b[0], a[1] + b[1], a[2] + b[2])
    return (a[0] + b[0] + c[0], a[1] + b[1] + c[1], a[2] + b[2] + c[2])

