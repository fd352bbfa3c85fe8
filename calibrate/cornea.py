"""The pupil seen through a generic cornea: which camera ray shows an eye's pupil centre, and back.

The head-mounted tracker's recalibration (seed-3 §2.6, :func:`calibrate.hmgt.recalibrate`) must say
which pupil direction the eye camera saw before the eye moved in front of it. Through the cornea the
pupil appears where refraction puts it, and where that is depends on the angle the camera views the
eye from, which the eye's shift changes: a fixed apparent pupil (the paraxial entrance pupil on a
sphere about the rotation centre) leaves ~0.1 deg that this model removes (benchmarks/hmgt_comparison.py).

The cornea is one refracting sphere (Le Grand's schematic eye: radius 7.8 mm, index 1.3375) with
the pupil's centre 3.5 mm behind its apex and 11 mm ahead of the eye's rotation centre, the
population means drivers.sim.eye_camera draws its subjects about. The pupil's centre is imaged
as a point (the ray from the camera that reaches it after refraction), not as the centre of the
imaged outline's ellipse. Frames: every point and direction in one frame (the scene camera's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Cornea:
    pupil_m: float = 0.011  # the pupil's centre ahead of the rotation centre, along the optical axis
    pupil_depth_m: float = 0.0035  # behind the corneal apex
    radius_m: float = 0.0078
    refractive_index: float = 1.3375

    @property
    def centre_m(self) -> float:
        """The corneal sphere's centre ahead of the rotation centre."""
        return self.pupil_m + self.pupil_depth_m - self.radius_m


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def across(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit directions across each unit direction (N, 3)."""
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = _unit(np.cross(d, helper))
    return e1, np.cross(d, e1)


def _miss(cornea: Cornea, c: np.ndarray, V: np.ndarray, X: np.ndarray, o: np.ndarray) -> np.ndarray:
    """(N, 3) how far each camera ray ``c + t V``, refracted into the cornea of the eye at ``X`` looking along ``o``,
    passes the pupil's centre (NaN where it misses the cornea)."""
    centre, pupil = X + cornea.centre_m * o, X + cornea.pupil_m * o
    oc = c - centre
    b = np.sum(V * oc, axis=-1)
    disc = b * b - (np.sum(oc * oc, axis=-1) - cornea.radius_m ** 2)
    with np.errstate(invalid="ignore"):
        surface = c + (-b - np.sqrt(np.where(disc >= 0.0, disc, np.nan)))[:, None] * V
    normal = (surface - centre) / cornea.radius_m
    cos_in, eta = -np.sum(V * normal, axis=-1), 1.0 / cornea.refractive_index
    with np.errstate(invalid="ignore"):
        inside = eta * V + (eta * cos_in - np.sqrt(1.0 - eta ** 2 * (1.0 - cos_in ** 2)))[:, None] * normal
    along = np.sum((pupil - surface) * inside, axis=-1)
    return surface + along[:, None] * inside - pupil


def _newton(residual, x: np.ndarray, iterations: int) -> np.ndarray:
    """Unit directions ``x`` (N, 3) moved across themselves towards ``residual(x) = 0`` (N, 3): ``iterations``
    Gauss-Newton steps with forward differences, every row on its own (a row whose residual is not finite or
    whose Jacobian is singular stays where it is)."""
    h = 1e-6
    for _ in range(iterations):
        e1, e2 = across(x)
        r = residual(x)
        J = np.stack([(residual(_unit(x + h * e1)) - r) / h, (residual(_unit(x + h * e2)) - r) / h], axis=-1)
        JtJ, Jtr = np.einsum("nki,nkj->nij", J, J), np.einsum("nki,nk->ni", J, r)
        finite = np.isfinite(JtJ).all(axis=(1, 2)) & np.isfinite(Jtr).all(axis=1)
        ok = finite & (np.abs(np.linalg.det(np.where(finite[:, None, None], JtJ, 0.0))) > 1e-30)
        step = np.zeros((len(x), 2))
        step[ok] = -np.linalg.solve(JtJ[ok], Jtr[ok][..., None])[..., 0]
        x = _unit(x + step[:, :1] * e1 + step[:, 1:] * e2)
    return x


def camera_rays(c, X, o, cornea: Cornea = Cornea(), start=None, iterations: int = 5) -> np.ndarray:
    """(N, 3) the unit rays from the camera centre ``c`` (3,) that show the pupil centres of eyes at ``X`` ((3,) or
    (N, 3): rotation centres) looking along optical axes ``o`` (N, 3); ``start``: rays to begin from."""
    o = np.asarray(o, dtype=float)
    X, c = np.broadcast_to(np.asarray(X, dtype=float), o.shape), np.asarray(c, dtype=float)
    V0 = _unit(X + cornea.pupil_m * o - c) if start is None else np.asarray(start, dtype=float)
    return _newton(lambda V: _miss(cornea, c, V, X, o), V0, iterations)


def optical_axes(c, V, X, start, cornea: Cornea = Cornea()) -> np.ndarray:
    """(N, 3) the optical axes of eyes at ``X`` whose pupil centres the camera at ``c`` sees along ``V`` (N, 3): the
    inverse of :func:`camera_rays`, from the axes ``start`` (N, 3)."""
    V = np.asarray(V, dtype=float)
    X = np.broadcast_to(np.asarray(X, dtype=float), V.shape)
    return _newton(lambda o: camera_rays(c, X, o, cornea, start=V) - V, np.asarray(start, dtype=float), 4)
