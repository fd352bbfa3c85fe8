"""Simulated IR eye cameras of a head-mounted gaze tracker (HMGT), ray-traced through the cornea.

The eye frame has its origin at the eyeball rotation centre (:func:`drivers.sim.eyes.
eye_centres_head`) and ``+z`` along the optical axis (:func:`~drivers.sim.eyes.optical_axes_head`,
Fick orientation, no torsion). Along that axis (:func:`eye_layout`, defaults :class:`EyeOptics`):

* the pupil/iris plane at ``z = EyeModel.eyeball_radius_m`` (11 mm), so the pupil centre is exactly
  :func:`~drivers.sim.eyes.pupil_centres_head`;
* the corneal apex ``pupil_depth_m`` = 3.5 mm in front of it (anterior chamber depth 3.6 mm in
  the Gullstrand and Le Grand schematic eyes, Atchison & Smith 2000, "Optics of the Human Eye";
  the iris plane lies a little in front of the lens vertex);
* the cornea a single refracting sphere of radius 7.8 mm (Le Grand anterior cornea) whose centre
  is therefore ``eyeball_radius_m - (7.8 - 3.5) mm`` = 6.7 mm from the rotation centre. Tracker
  models put it ~5.3-5.7 mm from the rotation centre (5.7 = Fry & Hill's 1962 13.5 mm rotation
  centre depth less 7.8 mm); the ~1 mm difference comes from EyeModel's 11 mm pupil distance and
  is kept so both modules agree (the apex sits 14.5 mm from the rotation centre, 1 mm deeper
  than Fry & Hill's mean; a 10 mm ``eyeball_radius_m`` would give 5.7 mm and 13.5 mm);
* refractive index 1.3375 behind it (the keratometric index, which lumps cornea and aqueous into
  one surface; Guestrin & Eizenman 2006, IEEE TBME 53(6):1124, use the same model);
* an iris disc of radius 6 mm (white-to-white corneal diameter 11.7 mm, Ruefer et al. 2005,
  Cornea 24(3):259); the corneal sphere meets the iris plane at 6.5 mm (the limbus), where the
  sclera, a sphere about the rotation centre through that circle (12.8 mm radius), takes over.

With these numbers the paraxial entrance pupil lies 2.95 mm behind the apex, magnified 1.128
times (:func:`paraxial_entrance_pupil`; Atchison & Smith give ~1.13). Images are IR dark-pupil:
pupil dark, iris mid grey with a synthetic radial texture, limbus darker, sclera bright, skin a
lighter mid grey, one corneal glint per IR LED, and on request an upper eyelid with its lash line
(``render_eye_image(upper_lid_m=...)``). Pure numpy; cv2 only fits and detects ellipses. Bad input raises :class:`acquire.errors.ConfigError` naming field and value.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from acquire.errors import ConfigError, FrameError
from acquire.frames import check_transform, invert_transform, make_transform
from drivers.sim.eyes import EyeModel, eye_centres_head, optical_axes_head

__all__ = ["SIDES", "EyeOptics", "EyeLayout", "eye_layout", "paraxial_entrance_pupil", "refract",
           "HeadsetGeometry", "render_eye_image", "pupil_ellipse_image", "pupil_centre_image", "pupil_centres_image",
           "pupil_direction_cam", "detect_pupil", "Slippage", "draw_slippage"]

SIDES = ("left", "right")

# IR grey levels (modelling choices with the ordering of dark-pupil IR images).
_PUPIL, _LIMBUS, _IRIS, _SCLERA, _SKIN = 15.0, 70.0, 105.0, 215.0, 150.0


def _number_in(value: Any, name: str, lo: float, hi: float, unit: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(out) and lo <= out <= hi):
        raise ConfigError(f"{name} = {value!r} is outside [{lo:g}, {hi:g}] {unit}; check the unit")
    return out


def _check_rng(rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ConfigError(f"rng must be a numpy.random.Generator (numpy.random.default_rng(seed)), "
                          f"got {type(rng).__name__}")
    return rng


@dataclass(frozen=True)
class EyeOptics:
    """Cornea and iris constants (sources in the module docstring); lengths in metres."""

    cornea_radius_m: float = 7.8e-3
    pupil_depth_m: float = 3.5e-3
    refractive_index: float = 1.3375
    iris_radius_m: float = 6.0e-3

    def __post_init__(self) -> None:
        for name, lo, hi, unit in (("cornea_radius_m", 5e-3, 11e-3, "m"),
                                   ("pupil_depth_m", 1e-3, 6e-3, "m"),
                                   ("refractive_index", 1.0, 2.0, ""),
                                   ("iris_radius_m", 3e-3, 8e-3, "m")):
            object.__setattr__(self, name, _number_in(getattr(self, name), f"EyeOptics.{name}",
                                                      lo, hi, unit))


@dataclass(frozen=True)
class EyeLayout:
    """One eye's surfaces in the eye frame (origin: rotation centre, ``+z``: optical axis), m."""

    cornea_centre_z_m: float
    apex_z_m: float
    iris_plane_z_m: float
    cornea_radius_m: float
    pupil_radius_m: float
    iris_radius_m: float
    limbus_radius_m: float
    sclera_radius_m: float
    refractive_index: float


def eye_layout(eye_model: EyeModel, optics: EyeOptics = EyeOptics()) -> EyeLayout:
    """Derive the surfaces so the pupil centre stays where :mod:`drivers.sim.eyes` puts it."""
    if not isinstance(eye_model, EyeModel) or not isinstance(optics, EyeOptics):
        raise ConfigError(f"eye_layout takes an EyeModel and an EyeOptics, got "
                          f"{type(eye_model).__name__} and {type(optics).__name__}")
    iris_z, rc = eye_model.eyeball_radius_m, optics.cornea_radius_m
    limbus = math.sqrt(rc**2 - (rc - optics.pupil_depth_m) ** 2)
    pupil = eye_model.pupil_diameter_m / 2.0
    if not pupil < optics.iris_radius_m < limbus:
        raise ConfigError(f"need pupil radius {pupil * 1e3:.2f} mm < iris_radius_m "
                          f"{optics.iris_radius_m * 1e3:.2f} mm < limbus radius {limbus * 1e3:.2f} "
                          f"mm (where the cornea meets the iris plane); adjust EyeOptics")
    return EyeLayout(cornea_centre_z_m=iris_z + optics.pupil_depth_m - rc,
                     apex_z_m=iris_z + optics.pupil_depth_m, iris_plane_z_m=iris_z,
                     cornea_radius_m=rc, pupil_radius_m=pupil, iris_radius_m=optics.iris_radius_m,
                     limbus_radius_m=limbus, sclera_radius_m=math.hypot(iris_z, limbus),
                     refractive_index=optics.refractive_index)


def paraxial_entrance_pupil(optics: EyeOptics = EyeOptics()) -> tuple[float, float]:
    """``(depth_m, magnification)`` of the pupil's image through a single spherical surface.

    Refraction at a sphere (Hecht, "Optics", 5th ed., Eq. 5.8, ``n1/s + n2/s' = (n2 - n1)/R``)
    with the pupil at ``s = pupil_depth`` inside (``n1 = n``), air outside and the centre of
    curvature on the object side (``R = -r``) gives a virtual image at depth
    ``1 / (n/s - (n - 1)/r)`` behind the apex and lateral magnification ``n * depth / s``.
    """
    n, s, r = optics.refractive_index, optics.pupil_depth_m, optics.cornea_radius_m
    depth = 1.0 / (n / s - (n - 1.0) / r)
    return depth, n * depth / s


def _refract(d: np.ndarray, normal: np.ndarray, n1: float, n2: float) -> np.ndarray:
    """Unchecked core of :func:`refract`."""
    eta = n1 / n2
    cos_i = -np.sum(d * normal, axis=-1, keepdims=True)
    k = 1.0 - eta**2 * (1.0 - cos_i**2)
    root = np.sqrt(np.where(k >= 0.0, k, np.nan))
    return eta * d + (eta * cos_i - root) * normal


def refract(d: Any, normal: Any, n1: float, n2: float) -> np.ndarray:
    """Snell's law in vector form: the transmitted unit direction, NaN on total internal reflection.

    ``t = eta d + (eta cos_i - sqrt(1 - eta^2 (1 - cos_i^2))) n`` with ``eta = n1 / n2`` and
    ``cos_i = -d . n``: the standard vector form (Glassner (ed.) 1989, "An Introduction to Ray
    Tracing"; de Greve 2006, "Reflections and Refractions in Ray Tracing"), equivalent to
    ``n1 sin(theta1) = n2 sin(theta2)`` with ``t`` in the plane of ``d`` and ``n``. ``d``:
    (..., 3) unit incident directions; ``normal``: unit normals facing them (``d . n < 0``).
    """
    d, normal = np.asarray(d, dtype=float), np.asarray(normal, dtype=float)
    units = [v.shape[-1:] == (3,) and np.allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-9)
             for v in (d, normal)]
    if not all(units) or (np.sum(d * normal, axis=-1) > 0).any():
        raise ConfigError(f"d {d.shape} and normal {normal.shape} must be (..., 3) unit vectors "
                          f"with the normal facing the incident ray (d . normal <= 0)")
    n1, n2 = _number_in(n1, "n1", 1.0, 4.0, ""), _number_in(n2, "n2", 1.0, 4.0, "")
    return _refract(d, normal, n1, n2)


# --------------------------------------------------------------------------------------------
# the headset


def _look_at_head(position_head: np.ndarray, target_head: np.ndarray) -> np.ndarray:
    """``T_head_cam`` of an OpenCV camera at ``position_head`` aimed at ``target_head``, image
    "down" as near to head ``-y`` as the aim allows."""
    z = target_head - position_head
    z /= np.linalg.norm(z)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return make_transform(np.column_stack([x, np.cross(z, x), z]), position_head)


def _default_eye_cam(side: str) -> np.ndarray:
    """Below, in front and 10 mm temporal of the default eye, aimed at its resting pupil: the
    camera is ~38 mm from the apex and ~33 deg below the optical axis, like Pupil-Labs Core arms
    (a modelling choice, not a measured pose)."""
    centre = eye_centres_head(EyeModel())[SIDES.index(side)]
    temporal = 1.0 if side == "left" else -1.0  # the head's +x is the subject's left
    position = centre + np.array([0.010 * temporal, -0.020, 0.045])
    return _look_at_head(position, centre + np.array([0.0, 0.0, EyeModel().eyeball_radius_m]))


@dataclass(frozen=True, eq=False)
class HeadsetGeometry:
    """Where the headset's cameras sit on the head (``T_head_<cam>``, OpenCV axes) and the eye
    cameras' pinhole intrinsics (pixel centres at integer ``(u, v)``, OpenCV convention).

    Defaults: eye cameras from :func:`_default_eye_cam`; the scene camera 25 mm above and 20 mm
    ahead of the cyclopean eye looking straight ahead (over the nose bridge, as on Pupil Labs
    Neon; a modelling choice); 320 x 240 px eye images (a Pupil Core 120 Hz eye-camera mode) with
    ``fx = fy = 160`` px, a 90 deg horizontal field of view; two IR LEDs 6 mm either side of the
    lens, each a Gaussian emitter of ``ir_led_size_m`` sd (its size plus optical blur).
    """

    T_head_eye_cam_left: np.ndarray = field(default_factory=lambda: _default_eye_cam("left"))
    T_head_eye_cam_right: np.ndarray = field(default_factory=lambda: _default_eye_cam("right"))
    T_head_scene_cam: np.ndarray = field(default_factory=lambda: make_transform(
        np.diag([-1.0, -1.0, 1.0]), [0.0, 0.025, 0.020]))
    width_px: int = 320
    height_px: int = 240
    fx_px: float = 160.0
    fy_px: float = 160.0
    cx_px: float = 159.5
    cy_px: float = 119.5
    ir_leds_cam_m: tuple[tuple[float, float, float], ...] = ((0.006, 0.0, 0.0),
                                                             (-0.006, 0.0, 0.0))
    ir_led_size_m: float = 0.002

    def __post_init__(self) -> None:
        for name in ("T_head_eye_cam_left", "T_head_eye_cam_right", "T_head_scene_cam"):
            T = _pose(getattr(self, name), f"HeadsetGeometry.{name}").copy()
            T.setflags(write=False)
            object.__setattr__(self, name, T)
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 16:
                raise ConfigError(f"HeadsetGeometry.{name} must be an integer >= 16 px, "
                                  f"got {value!r}")
        for name, lo, hi, unit in (("fx_px", 1.0, 1e5, "px"), ("fy_px", 1.0, 1e5, "px"),
                                   ("cx_px", -1e5, 1e5, "px"), ("cy_px", -1e5, 1e5, "px"),
                                   ("ir_led_size_m", 1e-5, 0.02, "m")):
            value = _number_in(getattr(self, name), f"HeadsetGeometry.{name}", lo, hi, unit)
            object.__setattr__(self, name, value)
        leds = np.asarray(self.ir_leds_cam_m, dtype=float)
        if leds.ndim != 2 or leds.shape[1] != 3 or not np.isfinite(leds).all():
            raise ConfigError(f"HeadsetGeometry.ir_leds_cam_m must be finite (x, y, z) triples in "
                              f"metres, got {self.ir_leds_cam_m!r}")

    @property
    def K(self) -> np.ndarray:
        """The eye cameras' 3x3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px],
                         [0.0, 0.0, 1.0]])

    def T_head_eye_cam(self, side: str) -> np.ndarray:
        return self.T_head_eye_cam_left if _side_index(side) == 0 else self.T_head_eye_cam_right

    def slipped(self, T_slip: Any) -> HeadsetGeometry:
        """The headset after a slip (:class:`Slippage`): every ``T_head_<cam>`` becomes
        ``T_slip @ T_head_<cam>``, so the cameras keep their poses relative to each other."""
        T_slip = _pose(T_slip, "T_slip")
        return dataclasses.replace(self, T_head_eye_cam_left=T_slip @ self.T_head_eye_cam_left,
                                   T_head_eye_cam_right=T_slip @ self.T_head_eye_cam_right,
                                   T_head_scene_cam=T_slip @ self.T_head_scene_cam)


def _pose(T: Any, name: str) -> np.ndarray:
    """``check_transform`` with its FrameError raised as the ConfigError bad settings give."""
    try:
        return check_transform(T, name)
    except FrameError as exc:
        raise ConfigError(str(exc)) from None


def _side_index(side: Any) -> int:
    if side not in SIDES:
        raise ConfigError(f"side must be 'left' or 'right', got {side!r}")
    return SIDES.index(side)


def _T_eye_eye_cam(eye_model: EyeModel, side: str, visual_axis_head: Any,
                   geometry: HeadsetGeometry) -> np.ndarray:
    """Pose of the eye camera in the eye frame for a given visual axis (head frame, (3,))."""
    if not isinstance(geometry, HeadsetGeometry):
        raise ConfigError(f"geometry must be a HeadsetGeometry, got {type(geometry).__name__}")
    return invert_transform(_T_head_eye(eye_model, side, visual_axis_head)) @ geometry.T_head_eye_cam(side)


def _T_head_eye(eye_model: EyeModel, side: str, visual_axis_head: Any) -> np.ndarray:
    """The eye frame in the head frame for a given visual axis (head frame, (3,))."""
    i = _side_index(side)
    axis = np.asarray(visual_axis_head, dtype=float)
    if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) == 0:
        raise ConfigError(f"visual_axis_head must be a finite non-zero (3,) direction, got "
                          f"{visual_axis_head!r}")
    optical = optical_axes_head(eye_model, np.stack([axis, axis]))[0, i]
    yaw = math.atan2(optical[0], optical[2])  # Fick gimbal, as in drivers.sim.eyes
    pitch = math.atan2(-optical[1], math.hypot(optical[0], optical[2]))
    return make_transform(Rotation.from_euler("YX", [yaw, pitch]), eye_centres_head(eye_model)[i])


# --------------------------------------------------------------------------------------------
# ray tracing


class _Hits(NamedTuple):
    grey: np.ndarray       #: (N,) base grey level of what the ray sees
    on_cornea: np.ndarray  #: (N,) bool: the ray entered the corneal cap
    iris_xy_m: np.ndarray  #: (N, 2) where the refracted ray meets the iris plane, NaN if not
    point: np.ndarray      #: (N, 3) first surface hit (NaN on skin)
    normal: np.ndarray     #: (N, 3) outward unit normal there


def _ray_sphere(o: np.ndarray, d: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Parameter of the first crossing of rays ``o + t d`` (unit ``d``) with a sphere, or NaN."""
    oc = o - centre
    b = np.sum(d * oc, axis=-1)
    disc = b * b - (np.sum(oc * oc, axis=-1) - radius**2)
    return -b - np.sqrt(np.where(disc >= 0.0, disc, np.nan))


def _iris_grey(xy: np.ndarray, lay: EyeLayout) -> np.ndarray:
    """Iris grey level: radial fibres (a sine in the polar angle) darkening towards the limbus."""
    phi = np.arctan2(xy[:, 1], xy[:, 0])
    frac = (np.hypot(xy[:, 0], xy[:, 1]) - lay.pupil_radius_m) / (lay.iris_radius_m -
                                                                 lay.pupil_radius_m)
    return _IRIS + 15.0 * np.sin(40.0 * phi + 2.0 * np.sin(7.0 * phi)) - 25.0 * frac


def _trace(o: np.ndarray, d: np.ndarray, lay: EyeLayout) -> _Hits:
    """Follow eye-frame rays ``o + t d`` through the cornea onto the iris plane (vectorised).

    The eye's surface is the corneal cap (``z >= iris plane``) and the sclera below it; a ray
    whose first hit is the cap is refracted (:func:`_refract`, air -> ``n``) and meets the iris
    plane unless it leaves the corneal sphere first (grazing rays, drawn as sclera).
    """
    n = len(d)
    c_cornea = np.array([0.0, 0.0, lay.cornea_centre_z_m])
    t_c = _ray_sphere(o, d, c_cornea, lay.cornea_radius_m)
    t_s = _ray_sphere(o, d, np.zeros(3), lay.sclera_radius_m)
    p_c, p_s = o + t_c[:, None] * d, o + t_s[:, None] * d
    sclera_hit = (t_s > 0) & (p_s[:, 2] < lay.iris_plane_z_m)
    on_cornea = (t_c > 0) & (p_c[:, 2] >= lay.iris_plane_z_m) & ~(sclera_hit & (t_s < t_c))
    on_sclera = ~on_cornea & (t_s > 0)
    point = np.where(on_cornea[:, None], p_c, np.where(on_sclera[:, None], p_s, np.nan))
    normal = np.where(on_cornea[:, None], (point - c_cornea) / lay.cornea_radius_m,
                      point / lay.sclera_radius_m)
    cos_view = np.clip(-np.sum(d * normal, axis=-1), 0.0, 1.0)
    grey = np.where(on_sclera, _SCLERA * (0.55 + 0.45 * cos_view), _SKIN)

    iris_xy = np.full((n, 2), np.nan)
    idx = np.flatnonzero(on_cornea)
    inside = _refract(d[idx], normal[idx], 1.0, lay.refractive_index)
    s_plane = (lay.iris_plane_z_m - point[idx, 2]) / inside[:, 2]
    s_exit = -2.0 * np.sum(inside * (point[idx] - c_cornea), axis=-1)  # chord inside the sphere
    reach = (s_plane > 0) & (s_plane < s_exit)
    xy = (point[idx] + s_plane[:, None] * inside)[:, :2]
    rho = np.hypot(xy[:, 0], xy[:, 1])
    grey_cornea = np.where(rho < lay.pupil_radius_m, _PUPIL,
                           np.where(rho < lay.iris_radius_m, _iris_grey(xy, lay), _LIMBUS))
    grey[idx] = np.where(reach, grey_cornea, _SCLERA * 0.6)
    iris_xy[idx[reach]] = xy[reach]
    return _Hits(grey, on_cornea, iris_xy, point, normal)


def _pixel_rays_cam(geometry: HeadsetGeometry, uv_px: np.ndarray) -> np.ndarray:
    """(N, 3) unit rays through pixels ``uv_px`` (N, 2): back-projection ``K^-1 [u v 1]``."""
    rays = np.column_stack([(uv_px[:, 0] - geometry.cx_px) / geometry.fx_px,
                            (uv_px[:, 1] - geometry.cy_px) / geometry.fy_px, np.ones(len(uv_px))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _glint_grey(hits: _Hits, d: np.ndarray, T_eye_cam: np.ndarray,
                geometry: HeadsetGeometry) -> np.ndarray:
    """Specular corneal reflections: rays mirrored at the cornea (``r = d - 2 (d . n) n``) that
    pass an IR LED light up with a Gaussian of their miss distance (sd ``ir_led_size_m``)."""
    glint = np.zeros(len(d))
    idx = np.flatnonzero(hits.on_cornea)
    p, nrm = hits.point[idx], hits.normal[idx]
    r = d[idx] - 2.0 * np.sum(d[idx] * nrm, axis=-1, keepdims=True) * nrm
    for led_cam in np.asarray(geometry.ir_leds_cam_m, dtype=float).reshape(-1, 3):
        to_led = T_eye_cam[:3, :3] @ led_cam + T_eye_cam[:3, 3] - p
        along = np.sum(to_led * r, axis=-1)
        miss = np.linalg.norm(to_led - along[:, None] * r, axis=-1)
        lit = 255.0 * np.exp(-0.5 * (miss / geometry.ir_led_size_m) ** 2) * (along > 0)
        glint[idx] = np.maximum(glint[idx], lit)
    return glint


def render_eye_image(eye_model: EyeModel, side: str, visual_axis_head: Any,
                     geometry: HeadsetGeometry, rng: np.random.Generator | None = None, *,
                     optics: EyeOptics = EyeOptics(), noise_sd: float = 2.0,
                     glints: bool = True, upper_lid_m: float | None = None) -> np.ndarray:
    """The ``side`` eye camera's mono8 image (height, width) for one visual axis (head frame).

    One ray per pixel centre, traced by :func:`_trace`; glints from :func:`_glint_grey`. Sensor
    noise is Gaussian, ``noise_sd`` grey levels, drawn from ``rng``; without ``rng`` the image is
    noiseless (and so deterministic either way for a given seed).

    ``upper_lid_m`` draws the upper eyelid: its margin an arc ``upper_lid_m`` above the eyeball
    centre in the head frame (curving down 0.5 x^2 / 12 mm sideways), skin above it and a dark
    0.6 mm lash line along it, over the eye's surface and its glints (:func:`_lid_grey`). About 4.5
    mm is an open eye looking ahead; less covers the cornea, as a drooping lid or a blink does.
    """
    lay = eye_layout(eye_model, optics)
    noise_sd = _number_in(noise_sd, "noise_sd", 0.0, 100.0, "grey levels")
    T_eye_cam = _T_eye_eye_cam(eye_model, side, visual_axis_head, geometry)
    u, v = np.meshgrid(np.arange(geometry.width_px), np.arange(geometry.height_px))
    d = _pixel_rays_cam(geometry, np.column_stack([u.ravel(), v.ravel()])) @ T_eye_cam[:3, :3].T
    # only the rays that come near the eye are traced (a tenth of them): the rest see skin whatever they pass
    bound_m = 1.01 * max(lay.sclera_radius_m, lay.apex_z_m)
    near = np.flatnonzero(np.isfinite(_ray_sphere(T_eye_cam[:3, 3], d, np.zeros(3), bound_m)))
    hits = _trace(T_eye_cam[:3, 3], d[near], lay)
    grey_near = hits.grey
    if glints:
        grey_near = np.maximum(grey_near, _glint_grey(hits, d[near], T_eye_cam, geometry))
    if upper_lid_m is not None:
        lid = _number_in(upper_lid_m, "upper_lid_m", -0.02, 0.02, "m")
        T_head_eye = _T_head_eye(eye_model, side, visual_axis_head)
        grey_near = _lid_grey(grey_near, hits.point @ T_head_eye[:3, :3].T, lid)
    grey = np.full(len(d), _SKIN)
    grey[near] = grey_near
    if rng is not None and noise_sd > 0:
        grey = grey + _check_rng(rng).normal(0.0, noise_sd, grey.shape)
    return np.clip(np.rint(grey), 0, 255).astype(np.uint8).reshape(geometry.height_px,
                                                                   geometry.width_px)


LID_CURVE_M = 0.012  # the lid margin's radius of curvature seen from the front (chosen)
_LASH_M, _LASH = 0.0006, 60.0  # the lash line's width and grey (darker than the iris, lighter than the pupil)


def _lid_grey(grey: np.ndarray, points_eye_head: np.ndarray, upper_lid_m: float) -> np.ndarray:
    """Where the eye's surface (its hit points relative to the eyeball centre, head axes) lies above the lid
    margin, skin; within ``_LASH_M`` below the margin's edge, the lash line. Rays that miss the eye stay skin."""
    x, y = points_eye_head[:, 0], points_eye_head[:, 1]
    margin = upper_lid_m - 0.5 * x ** 2 / LID_CURVE_M
    above = np.nan_to_num(y - margin, nan=-1.0)
    return np.where(above > _LASH_M, _SKIN, np.where(above > 0.0, _LASH, grey))


# --------------------------------------------------------------------------------------------
# the pupil as the camera sees it


def _refracted_pixels(xy_target: np.ndarray, uv0: np.ndarray, T_eye_cam: np.ndarray,
                      geometry: HeadsetGeometry, lay: EyeLayout) -> np.ndarray:
    """Pixels whose traced rays land on iris-plane points ``xy_target`` (N, 2): Newton's method
    from ``uv0`` with a central-difference Jacobian; NaN rows where no ray reaches the point."""
    def land(uv: np.ndarray) -> np.ndarray:
        d = _pixel_rays_cam(geometry, uv) @ T_eye_cam[:3, :3].T
        return _trace(T_eye_cam[:3, 3], d, lay).iris_xy_m

    uv, h = uv0.copy(), 1e-3
    for _ in range(30):
        residual = land(uv) - xy_target
        if np.isnan(residual).any() or np.abs(residual).max() < 1e-10:
            break
        jac = np.stack([(land(uv + [h, 0.0]) - land(uv - [h, 0.0])) / (2 * h),
                        (land(uv + [0.0, h]) - land(uv - [0.0, h])) / (2 * h)], axis=-1)
        if np.isnan(jac).any():
            break
        uv = uv - np.linalg.solve(jac, residual[..., None])[..., 0]
    ok = np.abs(land(uv) - xy_target).max(axis=1) < 1e-9
    return np.where(ok[:, None], uv, np.nan)


def pupil_ellipse_image(eye_model: EyeModel, side: str, visual_axis_head: Any,
                        geometry: HeadsetGeometry, *, optics: EyeOptics = EyeOptics(),
                        refract: bool = True,
                        n_points: int = 72) -> tuple[np.ndarray, np.ndarray, float]:
    """The pupil outline in the eye image as an ellipse ``(centre_uv_px, axes_px, angle_deg)``
    (full axis lengths, cv2.fitEllipse convention).

    ``n_points`` points of the pupil circle are imaged through the cornea (``refract=True``: the
    pixel whose traced ray lands on each, :func:`_refracted_pixels`) or by straight pinhole
    projection (``refract=False``, what a model ignoring the cornea predicts), then fitted with
    ``cv2.fitEllipse`` just as :func:`detect_pupil` fits the detected outline. Raises
    ConfigError when part of the pupil outline is not visible through the cornea.
    """
    import cv2

    lay = eye_layout(eye_model, optics)
    T_eye_cam = _T_eye_eye_cam(eye_model, side, visual_axis_head, geometry)
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 5:
        raise ConfigError(f"n_points must be an integer >= 5 (an ellipse fit), got {n_points!r}")
    phi = np.linspace(0.0, 2.0 * np.pi, n_points, endpoint=False)
    xy = lay.pupil_radius_m * np.column_stack([np.cos(phi), np.sin(phi)])
    points_eye = np.column_stack([xy, np.full(len(phi), lay.iris_plane_z_m)])
    T_cam_eye = invert_transform(T_eye_cam)
    points_cam = points_eye @ T_cam_eye[:3, :3].T + T_cam_eye[:3, 3]
    if (points_cam[:, 2] <= 0).any():
        raise ConfigError(f"the {side} pupil is behind its eye camera; check HeadsetGeometry")
    uv_px = (points_cam @ geometry.K.T)[:, :2] / points_cam[:, 2:]
    if refract:
        uv_px = _refracted_pixels(xy, uv_px, T_eye_cam, geometry, lay)
        if np.isnan(uv_px).any():
            raise ConfigError(f"the {side} pupil is not fully visible through the cornea from its "
                              f"eye camera for visual_axis_head = {np.asarray(visual_axis_head)}")
    (cu, cv), axes, angle = cv2.fitEllipse(uv_px.astype(np.float32))
    return np.array([cu, cv]), np.array(axes, dtype=float), float(angle)


def pupil_centre_image(eye_model: EyeModel, side: str, visual_axis_head: Any,
                       geometry: HeadsetGeometry, *, optics: EyeOptics = EyeOptics(),
                       refract: bool = True) -> np.ndarray:
    """(2,) apparent pupil centre ``uv_px``: the centre of :func:`pupil_ellipse_image`."""
    return pupil_ellipse_image(eye_model, side, visual_axis_head, geometry, optics=optics,
                               refract=refract)[0]


def pupil_centres_image(eye_model: EyeModel, side: str, visual_axes_head: Any, geometry: HeadsetGeometry, *,
                        optics: EyeOptics = EyeOptics(), n_points: int = 24) -> np.ndarray:
    """(M, 2) apparent pupil centres for M visual axes (M, 3) at once: :func:`pupil_centre_image`'s refracted
    ellipse centres with its ``n_points``, NaN where part of the pupil is not visible through the cornea.

    The same Newton iteration as :func:`_refracted_pixels`, run on every frame's outline points together
    (one trace of all of them per step instead of one per frame: the simulated sessions' pupil streams
    cost ~25x less); each point converges on its own, to the same 1e-9 m on the iris plane.
    """
    import cv2

    lay = eye_layout(eye_model, optics)
    axes = np.asarray(visual_axes_head, dtype=float).reshape(-1, 3)
    if not len(axes):
        return np.zeros((0, 2))
    i = _side_index(side)
    optical = optical_axes_head(eye_model, np.stack([axes, axes], axis=1))[:, i]
    yaw, pitch = np.arctan2(optical[:, 0], optical[:, 2]), np.arctan2(-optical[:, 1], np.hypot(optical[:, 0],
                                                                                                 optical[:, 2]))
    T_head_eye = np.tile(np.eye(4), (len(axes), 1, 1))
    T_head_eye[:, :3, :3] = Rotation.from_euler("YX", np.column_stack([yaw, pitch])).as_matrix()
    T_head_eye[:, :3, 3] = eye_centres_head(eye_model)[i]
    T_eye_cam = np.linalg.inv(T_head_eye) @ geometry.T_head_eye_cam(side)  # (M, 4, 4)
    phi = np.linspace(0.0, 2.0 * np.pi, n_points, endpoint=False)
    xy = lay.pupil_radius_m * np.column_stack([np.cos(phi), np.sin(phi)])
    points_eye = np.column_stack([xy, np.full(n_points, lay.iris_plane_z_m), np.ones(n_points)])
    points_cam = np.einsum("mij,nj->mni", np.linalg.inv(T_eye_cam), points_eye)[..., :3]  # (M, n, 3)
    ahead = (points_cam[..., 2] > 0).all(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = (points_cam @ geometry.K.T)[..., :2] / points_cam[..., 2:]
    R = np.repeat(T_eye_cam[:, :3, :3], n_points, axis=0)  # (M n, 3, 3)
    o = np.repeat(T_eye_cam[:, :3, 3], n_points, axis=0)
    target = np.tile(xy, (len(axes), 1))

    def land(uv_px: np.ndarray) -> np.ndarray:
        d = np.einsum("pij,pj->pi", R, _pixel_rays_cam(geometry, uv_px))
        return _trace(o, d, lay).iris_xy_m

    uv, h = np.where(np.repeat(ahead, n_points)[:, None], uv.reshape(-1, 2), np.nan), 1e-3
    for _ in range(30):
        residual = land(uv) - target
        moving = np.isfinite(residual).all(axis=1) & (np.abs(residual).max(axis=1) >= 1e-10)
        if not moving.any():
            break
        jac = np.stack([(land(uv + [h, 0.0]) - land(uv - [h, 0.0])) / (2 * h),
                        (land(uv + [0.0, h]) - land(uv - [0.0, h])) / (2 * h)], axis=-1)
        moving &= np.isfinite(jac).all(axis=(1, 2)) & (np.abs(np.linalg.det(np.nan_to_num(jac))) > 0)
        uv[moving] -= np.linalg.solve(jac[moving], residual[moving][..., None])[..., 0]
    landed = np.abs(land(uv) - target).max(axis=1) < 1e-9
    uv = np.where(landed[:, None], uv, np.nan).reshape(len(axes), n_points, 2)
    centres = np.full((len(axes), 2), np.nan)
    for k in np.flatnonzero(np.isfinite(uv).all(axis=(1, 2))):
        centres[k] = cv2.fitEllipse(uv[k].astype(np.float32))[0]
    return centres


def pupil_direction_cam(eye_model: EyeModel, side: str, visual_axis_head: Any,
                        geometry: HeadsetGeometry, *, optics: EyeOptics = EyeOptics(),
                        refract: bool = True) -> np.ndarray:
    """(3,) unit ray from the eye-camera centre to the apparent pupil centre, eye-camera frame.

    This is what a tracker observes (``K^-1 [u v 1]`` normalised) and the input of the HMGT
    polynomial that maps it onto the visual axis.
    """
    uv = pupil_centre_image(eye_model, side, visual_axis_head, geometry, optics=optics,
                            refract=refract)
    ray = np.linalg.solve(geometry.K, [uv[0], uv[1], 1.0])
    return ray / np.linalg.norm(ray)


Ellipse = tuple[tuple[float, float], tuple[float, float], float]  # cv2.RotatedRect as a tuple


def detect_pupil(image: Any, *, threshold: int = 40,
                 min_area_px: float = 10.0) -> tuple[np.ndarray, Ellipse] | None:
    """Dark-pupil detection: threshold, close (fills glints), open (drops noise specks), take
    the largest outer contour and fit an ellipse (``cv2.fitEllipse``, Fitzgibbon-style LSQ).

    Returns ``(centre_uv_px (2,), ((cu, cv), (axis_1, axis_2), angle_deg))`` or None when no
    dark blob of at least ``min_area_px`` is found (a blink, the eye turned away).
    """
    import cv2

    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ConfigError(f"image must be a 2D uint8 (mono8) array, got {img.dtype} {img.shape}")
    if not 0 < threshold < 255:
        raise ConfigError(f"threshold must be a grey level in (0, 255), got {threshold!r}")
    mask = (img < threshold).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE,
                            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    best = max(contours, key=cv2.contourArea, default=None)
    if best is None or len(best) < 5 or cv2.contourArea(best) < min_area_px:
        return None
    (cu, cv), axes, angle = cv2.fitEllipse(best)
    return np.array([cu, cv]), ((cu, cv), (float(axes[0]), float(axes[1])), float(angle))


# --------------------------------------------------------------------------------------------
# slippage


@dataclass(frozen=True)
class Slippage:
    """How far the headset moves on the head between wearings (or after a slip).

    Each draw is a rotation with rotation vector ~ N(0, rotation_sd^2 I) about ``pivot_head_m``
    (the nose bridge, where the frame rests) followed by a translation ~ N(0, translation_sd^2 I).
    The defaults, 1.5 mm and 1 deg per axis, give mean magnitudes of ~2.4 mm and ~1.6 deg (x1.6
    for a 3D normal): inside the per-task mean slippage of 0.26-4.05 mm and 0.10-1.81 deg
    measured with motion capture on 35 wearers of glasses and eye trackers ("Slippage of
    head-worn glasses during real-world behavior: an examination, dataset and testing protocol",
    as summarised in the pages corpus). Niehorster et al. 2020 (Behav. Res. Methods 52:1140) show
    such slips cost 0.8-3.1 deg of gaze accuracy on trackers that do not compensate. Isotropy and
    normality are modelling choices.
    """

    translation_sd_m: float = 0.0015
    rotation_sd_deg: float = 1.0
    pivot_head_m: tuple[float, float, float] = (0.0, 0.0, 0.02)

    def __post_init__(self) -> None:
        object.__setattr__(self, "translation_sd_m", _number_in(
            self.translation_sd_m, "Slippage.translation_sd_m", 0.0, 0.02, "m"))
        object.__setattr__(self, "rotation_sd_deg", _number_in(
            self.rotation_sd_deg, "Slippage.rotation_sd_deg", 0.0, 15.0, "deg"))
        pivot = np.asarray(self.pivot_head_m, dtype=float)
        if pivot.shape != (3,) or not np.isfinite(pivot).all():
            raise ConfigError(f"Slippage.pivot_head_m must be a finite (x, y, z) in metres, got "
                              f"{self.pivot_head_m!r}")

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One slip ``T_slip`` (4x4, head frame): new ``T_head_<cam> = T_slip @ T_head_<cam>``
        (:meth:`HeadsetGeometry.slipped`). Draw order: rotation vector, then translation."""
        rng = _check_rng(rng)
        R = Rotation.from_rotvec(np.radians(self.rotation_sd_deg) * rng.standard_normal(3))
        t = self.translation_sd_m * rng.standard_normal(3)
        pivot = np.asarray(self.pivot_head_m, dtype=float)
        return make_transform(R, pivot - R.apply(pivot) + t)


def draw_slippage(rng: np.random.Generator, translation_sd_m: float = 0.0015,
                  rotation_sd_deg: float = 1.0) -> np.ndarray:
    """``Slippage(translation_sd_m, rotation_sd_deg).draw(rng)``: one ``T_slip`` (4x4)."""
    return Slippage(translation_sd_m, rotation_sd_deg).draw(rng)
