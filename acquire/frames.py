"""SE(3) helpers, pose interpolation and a graph of static frames: the one place gazerig does this.

Conventions (see DESIGN.md):

- A transform is a 4x4 homogeneous matrix named ``T_<to>_<from>``: ``T_world_cam`` maps points in
  camera coordinates into world coordinates, so chains read with touching frames,
  ``T_k_e = T_k_s @ T_s_e``.
- Quaternions are scalar-last ``quat_xyzw``, as in scipy, ROS, Foxglove and NatNet.
- Units are SI (metres); times are integer nanoseconds.

Rotation maths goes through :class:`scipy.spatial.transform.Rotation` rather than hand-written
code. Everything here is a pure function over numpy arrays (or a small in-memory graph), validates
its input and raises :class:`~acquire.errors.FrameError` -- with the offending values and what to
do -- instead of returning garbage. The validators follow pytransform3d's ``check_*`` style: they
return the cleaned-up array so callers can write ``T = check_transform(T, "T_world_cam")``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from acquire.errors import FrameError

__all__ = [
    "ORTHONORMAL_TOL",
    "QUAT_NORM_TOL",
    "check_transform",
    "make_transform",
    "transform_from_pos_quat",
    "pos_quat_from_transform",
    "invert_transform",
    "transform_points",
    "transform_from_dict",
    "transform_to_dict",
    "interpolate_transforms",
    "angle_between_deg",
    "FrameGraph",
]

#: How far ``R^T R`` may stray from the identity (max abs entry), how far ``det R`` may stray from
#: +1, and how far the bottom row may stray from [0, 0, 0, 1]. Products of a few dozen validated
#: transforms stay well inside it; a matrix typed with 6 decimals sits near its edge.
ORTHONORMAL_TOL = 1e-6

#: How far a quaternion's norm may stray from 1 (relative) before it is rejected rather than
#: silently normalised: a badly off norm usually means a wrong field order or a typo.
QUAT_NORM_TOL = 1e-6

_BOTTOM_ROW = np.array([0.0, 0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------------
# validation


def _as_float_array(value: Any, name: str) -> np.ndarray:
    """Convert to a float64 array, turning numpy's conversion errors into a FrameError."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FrameError(f"{name} must be numeric, got {value!r} ({exc})") from None


def _check_transforms(T: Any, name: str, *, tol: float = ORTHONORMAL_TOL) -> np.ndarray:
    """Validate a (..., 4, 4) stack of rigid transforms in one vectorised pass.

    Reports the first offending element by index so a bad pose in a long trajectory can be found.
    """
    T = _as_float_array(T, name)
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise FrameError(
            f"{name} must be a 4x4 homogeneous transform [[R, t], [0, 0, 0, 1]], got shape "
            f"{T.shape}; build one with make_transform(R, t_m)"
        )
    stack = T.reshape(-1, 4, 4)

    def where(i: int) -> str:
        if T.ndim == 2:
            return name
        index = ", ".join(str(int(k)) for k in np.unravel_index(i, T.shape[:-2]))
        return f"{name}[{index}]"

    finite = np.isfinite(stack).all(axis=(1, 2))
    if not finite.all():
        i = int(np.argmin(finite))
        raise FrameError(f"{where(i)} contains NaN or inf: {stack[i].tolist()}; fix its source")

    row_err = np.abs(stack[:, 3, :] - _BOTTOM_ROW).max(axis=1)
    if (row_err > tol).any():
        i = int(np.argmax(row_err))
        raise FrameError(
            f"{where(i)} has bottom row {stack[i, 3].tolist()}, expected [0, 0, 0, 1]; a rigid "
            f"transform is [[R, t], [0, 0, 0, 1]] (was it transposed, or is it a projection?)"
        )

    R = stack[:, :3, :3]
    ortho_err = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    if (ortho_err > tol).any():
        i = int(np.argmax(ortho_err))
        raise FrameError(
            f"{where(i)} rotation block is not orthonormal: max |R^T R - I| = {ortho_err[i]:.3g} "
            f"> {tol:g} (R = {R[i].tolist()}); it may hold a scale or shear, or too few digits -- "
            f"write it with more digits or give it as a quaternion"
        )

    det = np.linalg.det(R)
    det_err = np.abs(det - 1.0)
    if (det_err > tol).any():
        i = int(np.argmax(det_err))
        raise FrameError(
            f"{where(i)} rotation block has determinant {det[i]:.6g}, expected +1: it is a "
            f"reflection, not a rotation; check for a flipped axis (a left-handed frame)"
        )
    return T


def check_transform(T: Any, name: str = "T", *, tol: float = ORTHONORMAL_TOL) -> np.ndarray:
    """Validate one 4x4 rigid transform and return it as a float64 array.

    Checks shape, finiteness, the bottom row [0, 0, 0, 1] and that the rotation block is
    orthonormal with determinant +1, all within ``tol``. ``name`` (e.g. ``"T_world_cam"``) goes
    into the error so the user knows which transform of a rig is wrong. The input is not copied
    when it already is a float64 array.
    """
    T = _check_transforms(T, name, tol=tol)
    if T.ndim != 2:
        raise FrameError(f"{name} must be a single 4x4 transform, got a stack of shape {T.shape}")
    return T


def _check_vector3(v: Any, name: str) -> np.ndarray:
    v = _as_float_array(v, name)
    if v.shape != (3,):
        raise FrameError(f"{name} must be a 3-vector [x, y, z] in metres, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise FrameError(f"{name} contains NaN or inf: {v.tolist()}")
    return v


def _check_unit_quat(q: Any, name: str) -> np.ndarray:
    """Reject quaternions that are not unit rather than normalising them silently."""
    q = _as_float_array(q, name)
    if q.shape != (4,):
        raise FrameError(
            f"{name} must be a quaternion [x, y, z, w] (scalar last), got shape {q.shape}"
        )
    if not np.isfinite(q).all():
        raise FrameError(f"{name} contains NaN or inf: {q.tolist()}")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise FrameError(
            f"{name} = {q.tolist()} has norm {norm:.9g}, not 1 (tolerance {QUAT_NORM_TOL:g}); "
            f"normalise it (q / |q|) and check it is scalar-last [x, y, z, w]"
        )
    return q


# --------------------------------------------------------------------------------------------
# construction and conversion


def make_transform(R_or_rotation: Rotation | Any, t_m: Any) -> np.ndarray:
    """Build ``[[R, t], [0, 0, 0, 1]]`` from a 3x3 rotation matrix or a single scipy Rotation.

    A matrix must already be orthonormal with det +1 (it is checked, not repaired).
    """
    t_m = _check_vector3(t_m, "t_m")
    if isinstance(R_or_rotation, Rotation):
        if not R_or_rotation.single:
            raise FrameError(
                f"make_transform takes one rotation, got a Rotation holding {len(R_or_rotation)}"
            )
        R = R_or_rotation.as_matrix()
    else:
        R = _as_float_array(R_or_rotation, "R")
        if R.shape != (3, 3):
            raise FrameError(
                f"R must be a 3x3 rotation matrix or a scipy Rotation, got shape {R.shape}"
            )
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t_m
    return check_transform(T, "make_transform(R, t_m)")


def _quat_matrices(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of unit scalar-last quaternions (N, 4): the standard formula (e.g. Kuipers,
    "Quaternions and Rotation Sequences", Eq. 5.11), which a per-frame scipy Rotation costs ten times more for."""
    x, y, z, w = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def transform_from_pos_quat(p_m: Any, quat_xyzw: Any) -> np.ndarray:
    """Build a transform from a position in metres and a unit scalar-last quaternion."""
    q = _check_unit_quat(quat_xyzw, "quat_xyzw")
    T = np.eye(4)
    T[:3, :3] = _quat_matrices(q[None])[0]
    T[:3, 3] = _check_vector3(p_m, "p_m")
    return T


def transforms_from_pos_quat(p_m: Any, quat_xyzw: Any) -> np.ndarray:
    """(N, 4, 4) transforms from positions (N, 3) in metres and unit scalar-last quaternions (N, 4) at once:
    :func:`transform_from_pos_quat` for a whole track, with the same checks."""
    P, Q = _as_float_array(p_m, "p_m"), _as_float_array(quat_xyzw, "quat_xyzw")
    if P.ndim != 2 or P.shape[1] != 3 or Q.shape != (len(P), 4):
        raise FrameError(f"p_m (N, 3) and quat_xyzw (N, 4) must pair up, got shapes {P.shape} and {Q.shape}")
    if not (np.isfinite(P).all() and np.isfinite(Q).all()):
        raise FrameError("p_m and quat_xyzw must be finite")
    norm = np.linalg.norm(Q, axis=1)
    if (bad := np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOL)).size:
        raise FrameError(f"quat_xyzw[{bad[0]}] = {Q[bad[0]].tolist()} has norm {norm[bad[0]]:.9g}, not 1 (tolerance "
                         f"{QUAT_NORM_TOL:g}); normalise it (q / |q|) and check it is scalar-last [x, y, z, w]")
    T = np.tile(np.eye(4), (len(P), 1, 1))
    T[:, :3, :3] = _quat_matrices(Q.reshape(-1, 4))
    T[:, :3, 3] = P
    return T


def pos_quat_from_transform(T: Any) -> tuple[np.ndarray, np.ndarray]:
    """Split a transform into ``(p_m, quat_xyzw)``.

    The quaternion is canonical (w >= 0) so the same rotation always gives the same numbers.
    """
    T = check_transform(T)
    q = Rotation.from_matrix(T[:3, :3]).as_quat(canonical=True)
    return T[:3, 3].copy(), q


def invert_transform(T: Any) -> np.ndarray:
    """Inverse of a rigid transform in closed form, ``[[R^T, -R^T t], [0, 0, 0, 1]]``.

    Exact for rigid motions and cheaper and better conditioned than a general matrix inverse:
    ``invert_transform(T_world_cam)`` is ``T_cam_world``.
    """
    T = check_transform(T)
    R_t = T[:3, :3].T
    T_inv = np.eye(4)
    T_inv[:3, :3] = R_t
    T_inv[:3, 3] = -R_t @ T[:3, 3]
    return T_inv


def invert_transforms(T_stack: Any) -> np.ndarray:
    """Inverses of an (N, 4, 4) stack of rigid transforms, ``[R^T, -R^T t]`` each (not checked)."""
    T_stack = _as_float_array(T_stack, "T_stack")
    if T_stack.ndim != 3 or T_stack.shape[1:] != (4, 4):
        raise FrameError(f"T_stack must have shape (N, 4, 4), got {T_stack.shape}")
    R_t = np.transpose(T_stack[:, :3, :3], (0, 2, 1))
    inverse = np.tile(np.eye(4), (len(T_stack), 1, 1))
    inverse[:, :3, :3] = R_t
    inverse[:, :3, 3] = -np.einsum("nij,nj->ni", R_t, T_stack[:, :3, 3])
    return inverse


def transform_points(T: Any, p: Any) -> np.ndarray:
    """Map points through ``T``: ``transform_points(T_world_cam, p_cam)`` gives ``p_world``.

    ``p`` is one point (3,) or N points (N, 3); the result has the same shape.
    """
    T = check_transform(T)
    p = _as_float_array(p, "p")
    if p.shape == (3,) or (p.ndim == 2 and p.shape[1] == 3):
        return p @ T[:3, :3].T + T[:3, 3]
    raise FrameError(f"points must have shape (3,) or (N, 3), got {p.shape}")


# --------------------------------------------------------------------------------------------
# rig / calibration files

_DICT_KEYS = ("translation_m", "rotation_xyzw", "rotation_euler_deg", "matrix")
_EULER_KEYS = ("seq", "angles")


def transform_from_dict(d: Mapping[str, Any], name: str = "transform") -> np.ndarray:
    """Read a transform from its rig / calibration YAML form.

    Accepted forms (exactly one):

    - ``{translation_m: [x, y, z], rotation_xyzw: [x, y, z, w]}`` (the form written back);
    - ``{translation_m: [x, y, z], rotation_euler_deg: {seq: "xyz", angles: [a, b, c]}}`` with
      scipy's sequence rules: lower case = extrinsic (fixed axes), upper case = intrinsic;
    - ``{matrix: [[...], [...], [...], [...]]}`` a 4x4 row-major list.

    Unknown keys, mixed forms and non-unit quaternions are rejected rather than guessed at, since a
    silently wrong extrinsic ruins every downstream estimate. ``name`` labels the errors.
    """
    if not isinstance(d, Mapping):
        raise FrameError(
            f"{name} must be a mapping like "
            f"{{translation_m: [x, y, z], rotation_xyzw: [x, y, z, w]}}, "
            f"got {type(d).__name__}: {d!r}"
        )
    unknown = sorted(str(k) for k in d if k not in _DICT_KEYS)
    if unknown:
        raise FrameError(
            f"{name} has unknown key(s) {unknown}; allowed keys are {list(_DICT_KEYS)} "
            f"(translation_m with rotation_xyzw or rotation_euler_deg, or matrix alone)"
        )

    if "matrix" in d:
        others = sorted(k for k in d if k != "matrix")
        if others:
            raise FrameError(
                f"{name} gives 'matrix' together with {others}; give either the matrix alone or "
                f"translation_m with one rotation"
            )
        return check_transform(_as_float_array(d["matrix"], f"{name}.matrix"), f"{name}.matrix")

    rotation_keys = [k for k in ("rotation_xyzw", "rotation_euler_deg") if k in d]
    if len(rotation_keys) != 1 or "translation_m" not in d:
        raise FrameError(
            f"{name} has keys {sorted(d)}; it needs translation_m and exactly one of "
            f"rotation_xyzw / rotation_euler_deg (or a 4x4 matrix alone)"
        )
    t_m = _check_vector3(d["translation_m"], f"{name}.translation_m")

    if rotation_keys[0] == "rotation_xyzw":
        q = _check_unit_quat(d["rotation_xyzw"], f"{name}.rotation_xyzw")
        rotation = Rotation.from_quat(q)
    else:
        rotation = _rotation_from_euler_dict(d["rotation_euler_deg"], f"{name}.rotation_euler_deg")
    return make_transform(rotation, t_m)


def _rotation_from_euler_dict(e: Any, name: str) -> Rotation:
    if not isinstance(e, Mapping) or set(e) != set(_EULER_KEYS):
        got = sorted(e) if isinstance(e, Mapping) else repr(e)
        raise FrameError(
            f"{name} must be {{seq: \"xyz\", angles: [a, b, c]}} with exactly those keys, got {got}"
        )
    seq = e["seq"]
    angles = _as_float_array(e["angles"], f"{name}.angles")
    if not isinstance(seq, str) or not 1 <= len(seq) <= 3:
        raise FrameError(f"{name}.seq must be a string of 1 to 3 axes like \"xyz\", got {seq!r}")
    if angles.shape != (len(seq),) or not np.isfinite(angles).all():
        raise FrameError(
            f"{name}.angles must hold {len(seq)} finite angle(s) in degrees for seq {seq!r}, "
            f"got {angles.tolist()}"
        )
    try:
        return Rotation.from_euler(seq, angles, degrees=True)
    except ValueError as exc:
        raise FrameError(
            f"{name}.seq {seq!r} is not a valid axis sequence ({exc}); use letters x, y, z, all "
            f"lower case (extrinsic) or all upper case (intrinsic)"
        ) from None


def transform_to_dict(T: Any) -> dict[str, list[float]]:
    """Write a transform in the YAML form ``{translation_m: [...], rotation_xyzw: [...]}``.

    Values are plain Python floats so any YAML or JSON dumper can write them.
    """
    p_m, q = pos_quat_from_transform(T)
    return {"translation_m": [float(v) for v in p_m], "rotation_xyzw": [float(v) for v in q]}


# --------------------------------------------------------------------------------------------
# interpolation


def _check_times_ns(t: Any, name: str) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t))
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise FrameError(
            f"{name} must be a 1-D array of integer nanoseconds, got dtype {t.dtype} shape "
            f"{t.shape}; convert seconds with np.round(t_s * 1e9).astype(np.int64)"
        )
    return t.astype(np.int64)


def interpolate_transforms(t_ns: Any, T_stack: Any, t_query_ns: Any) -> np.ndarray:
    """Poses at query times from poses sampled at increasing times.

    ``t_ns`` (N,) strictly increasing integer ns, N >= 2; ``T_stack`` (N, 4, 4) the poses at those
    times; ``t_query_ns`` (M,) (or a scalar) integer ns inside ``[t_ns[0], t_ns[-1]]``. Returns
    (M, 4, 4): translation interpolated linearly, rotation by SLERP (scipy ``Slerp``, which takes
    the shorter arc). Queries outside the sampled range raise: extrapolating a pose is a guess the
    caller must make on purpose. Times are taken relative to ``t_ns[0]`` in integer arithmetic
    before going to float, so epoch-scale nanosecond stamps keep their resolution.
    """
    t_ns = _check_times_ns(t_ns, "t_ns")
    t_query_ns = _check_times_ns(t_query_ns, "t_query_ns")
    T_stack = _check_transforms(T_stack, "T_stack")
    if T_stack.ndim != 3 or T_stack.shape[0] != t_ns.shape[0]:
        raise FrameError(
            f"T_stack must have shape (N, 4, 4) with N = len(t_ns) = {t_ns.shape[0]}, "
            f"got {T_stack.shape}"
        )
    if t_ns.shape[0] < 2:
        raise FrameError(f"interpolation needs at least 2 poses, got {t_ns.shape[0]}")
    steps = np.diff(t_ns)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0))
        raise FrameError(
            f"t_ns must be strictly increasing, but t_ns[{i}] = {t_ns[i]} is followed by "
            f"t_ns[{i + 1}] = {t_ns[i + 1]}; sort the poses and drop duplicate stamps"
        )
    t0, t1 = int(t_ns[0]), int(t_ns[-1])
    outside = (t_query_ns < t0) | (t_query_ns > t1)
    if outside.any():
        bad = t_query_ns[outside]
        raise FrameError(
            f"{bad.size} query time(s) lie outside the sampled range [{t0}, {t1}] ns "
            f"(first: {int(bad[0])} ns); query only inside the range or extend the poses"
        )

    t_rel = (t_ns - t0).astype(np.float64)
    q_rel = (t_query_ns - t0).astype(np.float64)
    rotations = Slerp(t_rel, Rotation.from_matrix(T_stack[:, :3, :3]))(q_rel)
    out = np.tile(np.eye(4), (q_rel.shape[0], 1, 1))
    out[:, :3, :3] = rotations.as_matrix()
    for axis in range(3):
        out[:, axis, 3] = np.interp(q_rel, t_rel, T_stack[:, axis, 3])
    return out


# --------------------------------------------------------------------------------------------
# angles


def angle_between_deg(a: Any, b: Any) -> float | np.ndarray:
    """Angle in degrees between direction vectors: (3,) or (N, 3) each, broadcast together.

    Uses ``arctan2(|a x b|, a . b)``, which is accurate near 0 and 180 degrees where ``arccos`` of
    the normalised dot product loses most of its digits -- exactly where gaze errors live. The
    vectors need not be unit length; zero-length ones raise since they have no direction.
    Returns a float for two (3,) inputs, else an (N,) array.
    """
    a = _as_float_array(a, "a")
    b = _as_float_array(b, "b")
    for name, v in (("a", a), ("b", b)):
        if v.ndim not in (1, 2) or v.shape[-1] != 3:
            raise FrameError(f"{name} must have shape (3,) or (N, 3), got {v.shape}")
        if not np.isfinite(v).all():
            raise FrameError(f"{name} contains NaN or inf")
        norms = np.linalg.norm(v, axis=-1)
        if (norms == 0).any():
            raise FrameError(
                f"{name} has a zero-length vector (index {int(np.argmin(norms))}), which has no "
                f"direction; drop invalid samples before measuring angles"
            )
    try:
        np.broadcast_shapes(a.shape, b.shape)
    except ValueError:
        raise FrameError(f"a {a.shape} and b {b.shape} hold different numbers of vectors") from None
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    angle = np.degrees(np.arctan2(cross, dot))
    return float(angle) if angle.ndim == 0 else angle


# --------------------------------------------------------------------------------------------
# frame graph


class FrameGraph:
    """Static transforms between named frames, chained on demand.

    Edges are kept as a forest (no cycles), so every pair of connected frames is joined by exactly
    one chain and ``get`` can never return two different answers for the same pair. An edge that
    would close a loop -- the same edge twice, its inverse, or a longer cycle -- is rejected with
    the path that already exists; a redundant measurement belongs in calibration, not in the rig.

    >>> g = FrameGraph()
    >>> g.add("world", "rig", T_world_rig)           # doctest: +SKIP
    >>> g.add("rig", "cam", T_rig_cam)               # doctest: +SKIP
    >>> T_world_cam = g.get("world", "cam")          # T_world_rig @ T_rig_cam  # doctest: +SKIP
    """

    def __init__(self) -> None:
        # _adjacent[a][b] is T_a_b (maps frame b into frame a); each edge is stored both ways.
        self._adjacent: dict[str, dict[str, np.ndarray]] = {}
        self._edges: list[tuple[str, str, np.ndarray]] = []

    @property
    def frames(self) -> tuple[str, ...]:
        """Known frame names in the order they first appeared."""
        return tuple(self._adjacent)

    def __contains__(self, frame: object) -> bool:
        return frame in self._adjacent

    def __repr__(self) -> str:
        return f"FrameGraph(frames={list(self._adjacent)}, edges={len(self._edges)})"

    def edges(self) -> list[tuple[str, str, np.ndarray]]:
        """``(to_frame, from_frame, T_to_from)`` for every edge, as added (copies)."""
        return [(to, frm, T.copy()) for to, frm, T in self._edges]

    def add(self, to_frame: str, from_frame: str, T_to_from: Any) -> None:
        """Add the static transform ``T_<to_frame>_<from_frame>`` (maps from_frame into to_frame).

        The same edge twice, its inverse, or any edge closing a loop raises FrameError.
        """
        for label, frame in (("to_frame", to_frame), ("from_frame", from_frame)):
            if not isinstance(frame, str) or not frame:
                raise FrameError(f"{label} must be a non-empty frame name, got {frame!r}")
        if to_frame == from_frame:
            raise FrameError(
                f"cannot add a transform from frame {to_frame!r} to itself; a frame's pose in "
                f"itself is the identity"
            )
        T = check_transform(T_to_from, f"T_{to_frame}_{from_frame}").copy()
        if to_frame in self._adjacent and from_frame in self._adjacent:
            existing = self._find_path(to_frame, from_frame)
            if existing is not None:
                raise FrameError(
                    f"frames {to_frame!r} and {from_frame!r} are already joined by "
                    f"{' <- '.join(existing)}; adding T_{to_frame}_{from_frame} would make a "
                    f"cycle -- drop one of the transforms or merge them in calibration"
                )
        self._adjacent.setdefault(to_frame, {})[from_frame] = T
        self._adjacent.setdefault(from_frame, {})[to_frame] = invert_transform(T)
        self._edges.append((to_frame, from_frame, T))

    def path(self, to_frame: str, from_frame: str) -> list[str]:
        """Frames of the chain from ``to_frame`` to ``from_frame``, both included.

        Listed in product order: ``[a, b, c]`` means ``T_a_c = T_a_b @ T_b_c``.
        """
        self._check_known(to_frame)
        self._check_known(from_frame)
        found = self._find_path(to_frame, from_frame)
        if found is None:
            raise FrameError(
                f"no chain of transforms joins {to_frame!r} and {from_frame!r}: {to_frame!r} "
                f"reaches {sorted(self._component(to_frame))}, {from_frame!r} reaches "
                f"{sorted(self._component(from_frame))}; add a transform between the two groups"
            )
        return found

    def get(self, to_frame: str, from_frame: str) -> np.ndarray:
        """``T_<to_frame>_<from_frame>``, chained and inverted as needed along the unique path."""
        chain = self.path(to_frame, from_frame)
        T = np.eye(4)
        for a, b in zip(chain, chain[1:]):
            T = T @ self._adjacent[a][b]
        return T

    # -- internals ---------------------------------------------------------------------------

    def _check_known(self, frame: str) -> None:
        if frame not in self._adjacent:
            raise FrameError(
                f"unknown frame {frame!r}; known frames are {list(self._adjacent)} -- check the "
                f"spelling or add a transform that involves it"
            )

    def _find_path(self, start: str, goal: str) -> list[str] | None:
        """Breadth-first search from ``start`` to ``goal``; ``None`` when not connected."""
        previous: dict[str, str | None] = {start: None}
        queue = deque([start])
        while queue:
            frame = queue.popleft()
            if frame == goal:
                chain = [goal]
                while (before := previous[chain[-1]]) is not None:
                    chain.append(before)
                return chain[::-1]
            for neighbour in self._adjacent[frame]:
                if neighbour not in previous:
                    previous[neighbour] = frame
                    queue.append(neighbour)
        return None

    def _component(self, frame: str) -> set[str]:
        seen = {frame}
        stack = [frame]
        while stack:
            for neighbour in self._adjacent[stack.pop()]:
                if neighbour not in seen:
                    seen.add(neighbour)
                    stack.append(neighbour)
        return seen
