"""Task-space reference trajectories for tracking and point-to-point control.

Built-in references (frozen dataclasses, validated on construction with a ``ValueError`` naming
the field):

* :class:`HeaveSine`: the paper's heave sine of Fig. 10 (:func:`paper_fig10_periods`).
* :class:`MultiSine`: one sine per coordinate, for combined motions like the paper's Fig. 7.
* :class:`PointToPoint`: set points joined by quintic (minimum-jerk) blends, then held, or
  commanded as steps, as in the point-to-point experiments of Fig. 8 / Table 5.
* :class:`RandomSmooth`: random band-limited smooth motions for training, seeded.
* :class:`SampledTable`: a table ``(t, z, roll, pitch)`` (CSV) interpolated by a clamped cubic
  spline.

The references do not need the robot: centres are plain poses; ``about_home(params, ...)`` builds
the sine and random references about ``params.home_pose``. :func:`sample_reference` samples a
reference, maps it to slider positions, velocities and accelerations and checks, vectorised, that
every sample lies inside the robot's workspace.
"""

from prs3_env.references.base import TIME_TOLERANCE, Evaluation, Pose, Reference, periods_in
from prs3_env.references.point_to_point import PointToPoint, Segment
from prs3_env.references.random_smooth import RANDOM_MIN_FREQUENCY, RandomSmooth
from prs3_env.references.sampling import ReferenceSampler, ReferenceSamples, sample_reference
from prs3_env.references.sines import HeaveSine, MultiSine, paper_fig10_periods
from prs3_env.references.table import SampledTable

__all__ = [
    "RANDOM_MIN_FREQUENCY",
    "TIME_TOLERANCE",
    "Evaluation",
    "HeaveSine",
    "MultiSine",
    "PointToPoint",
    "Pose",
    "RandomSmooth",
    "Reference",
    "ReferenceSampler",
    "ReferenceSamples",
    "SampledTable",
    "periods_in",
    "Segment",
    "paper_fig10_periods",
    "sample_reference",
]
