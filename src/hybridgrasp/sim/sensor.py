"""A structured-light depth sensor's imperfections on a rendered depth image (``--sim.scene.depth-noise.sensor``).

``kinect``: a Kinect-v1-class structured-light camera (an IR projector 7.5 cm beside the IR camera, 580 px focal
length at 640 x 480, disparity resolved to 1/8 px), after

- Nguyen, Izadi & Lovell, *Modeling Kinect Sensor Noise for Improved 3D Reconstruction and Tracking*, 3DIMPVT 2012:
  axial noise sigma_z(z, theta) = 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2 + 0.1 mm m^0.5 / sqrt(z) theta^2 / (pi/2 -
  theta)^2, and lateral noise sigma_L(theta) = 0.8 px + 0.035 px theta / (pi/2 - theta) at the sensor's focal
  length, theta being the angle between the surface normal and the camera's axis;
- Khoshelham & Elberink, *Accuracy and Resolution of Kinect Depth Data for Indoor Mapping Applications*, Sensors
  2012: depth by triangulation from a disparity resolved to 1/8 px, so the depth step grows as z^2 / (f b)
  (about 1.1 mm at 0.625 m), and no depth where the projector's pattern cannot reach: the shadow beside every
  depth edge, on the side away from the projector.

Surfaces seen at more than ``STEEP_DEG`` from the camera's axis also return nothing (Nguyen et al. measure up to
70 degrees; beyond, the pattern is too stretched to match). Dark surfaces are not modelled: the objects here have
no measured IR albedo. Missing pixels are NaN, which the planners fill before planning
(``sim.views.fill_holes``), as they fill a real camera's.
"""

from __future__ import annotations

import numpy as np

SENSORS = ("none", "kinect")
FOCAL_PX = 580.0
"""The physical sensor's focal length in its own pixels (640 x 480)."""
BASELINE = 0.075
"""Projector-to-camera distance in metres, along the image's u axis."""
SUBPIXEL = 1.0 / 8.0
"""Disparity resolution in the sensor's pixels."""
STEEP_DEG = 75.0


def surface_angle(depth: np.ndarray, fx: float) -> np.ndarray:
    """Angle (radians) between each pixel's surface normal and the camera's axis, from the depth differences to
    its neighbours: along each axis the smaller of the two one-sided slopes, so a depth edge (one side steep,
    the other the pixel's own surface) is not read as a steep surface; the border repeats its neighbour."""
    z = np.pad(depth.astype(np.float64), 1, mode="edge")
    centre = z[1:-1, 1:-1]

    def along(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.fmin(np.abs(a - centre), np.abs(b - centre))

    slope = np.hypot(along(z[1:-1, :-2], z[1:-1, 2:]), along(z[:-2, 1:-1], z[2:, 1:-1]))
    return np.arctan(slope / np.maximum(centre / fx, 1e-9))


def axial_sigma(z: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Nguyen et al.'s axial standard deviation in metres (z in metres, theta in radians below pi/2)."""
    theta, z = np.minimum(theta, np.radians(89.0)), np.maximum(z, 0.05)
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / np.sqrt(z) * theta ** 2 / (np.pi / 2 - theta) ** 2


def lateral_sigma_px(theta: np.ndarray) -> np.ndarray:
    """Nguyen et al.'s lateral standard deviation, in the physical sensor's pixels."""
    theta = np.minimum(theta, np.radians(89.0))
    return 0.8 + 0.035 * theta / (np.pi / 2 - theta)


def projector_shadow(depth: np.ndarray, fx: float) -> np.ndarray:
    """Pixels the projector, ``BASELINE`` to the camera's +u side, cannot light: scanning each row from the
    projector's side, a pixel whose projector column lies at or beyond one already lit nearer the projector is
    hidden behind that surface (the disparity ordering test of rectified stereo)."""
    u = np.arange(depth.shape[1], dtype=np.float64)
    projector_u = u[None, :] - fx * BASELINE / depth.astype(np.float64)
    from_right = projector_u[:, ::-1]
    running = np.fmin.accumulate(from_right, axis=1)  # fmin: a hole (NaN) hides nothing
    before = np.concatenate([np.full((depth.shape[0], 1), np.inf), running[:, :-1]], axis=1)
    return (from_right > before + 0.5)[:, ::-1]  # half a pixel of slack: a sloped surface does not shadow itself


def kinect(depth: np.ndarray, fx: float, rng: np.random.Generator) -> np.ndarray:
    """The image as the sensor would return it: float32 metres, NaN where it returns nothing. ``fx``: the
    rendered image's focal length in its pixels (the sensor's noise is scaled from its own resolution)."""
    z = depth.astype(np.float64)
    theta = surface_angle(z, fx)
    missing = projector_shadow(depth, fx) | (theta > np.radians(STEEP_DEG))  # where the true surface returns nothing
    h, w = z.shape
    # lateral: each pixel reads the surface a little beside it (nearest neighbour: edges jump, they do not blur)
    shift = lateral_sigma_px(theta) * fx / FOCAL_PX
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    su = np.clip(np.rint(uu + rng.standard_normal((h, w)) * shift), 0, w - 1).astype(np.intp)
    sv = np.clip(np.rint(vv + rng.standard_normal((h, w)) * shift), 0, h - 1).astype(np.intp)
    z, theta = z[sv, su], theta[sv, su]
    z = z + rng.standard_normal((h, w)) * axial_sigma(z, theta)
    # disparity quantisation: d = f b / z, resolved to SUBPIXEL of the sensor's pixels
    disparity = np.rint(FOCAL_PX * BASELINE / z / SUBPIXEL) * SUBPIXEL
    z = FOCAL_PX * BASELINE / disparity
    return np.where(missing, np.nan, z).astype(np.float32)


__all__ = ["SENSORS", "axial_sigma", "kinect", "lateral_sigma_px", "projector_shadow", "surface_angle"]
