"""Dark-pupil detection on IR eye images: the pupil's centre to a fraction of a pixel, with a confidence.

The steps (each a well-worn part of open pupil detectors: Starburst, Li et al. 2005; the
edge-based ellipse fits of ExCuSe / ElSe, Fuhl et al. 2015-16; Pupil Labs' confidence as the
share of the outline supported):

1. a grey-level *opening* (5 x 5) removes the corneal glints, small bright spots inside the pupil;
2. the darkest compact blob: the image thresholded 30 % of the way from its darkest level to its
   median (dark pupil, mid-grey iris and skin), the mask opened (thin dark things such as a lash
   line go), and the connected component with the most area times roundness taken; its centroid
   is a first centre;
3. *rays* from that centre (``rays`` of them, all round): along each, the first place the grey
   level rises through the threshold, refined to the strongest rise within 2 px (a parabola
   through the gradient's peak), gives one sub-pixel edge point, kept when the iris lies 3 px
   beyond it (under IR the iris is the mid grey: brighter than the threshold, darker than skin
   and sclera); a ray that meets an eyelid finds its lash line or skin there and gives none;
4. an ellipse fitted to the edge points by RANSAC over 5-point fits (``cv2.fitEllipse``), then
   refitted to its inliers (within ``inlier_px``), and the rays cast again from its centre;
5. the *confidence* is the lesser of the inliers' share of the rays and the share of the fitted
   outline seen as one (dark 1.5 px inside it, iris 3 px outside): ~1 for a clear pupil, about
   the visible share of the outline when a lid covers part of it (the fit carries on under the
   lid, where the image is skin). A detection under :data:`MIN_CONFIDENCE` is returned with
   ``occluded`` set, so callers can reject it.

Pure functions of a mono8 image; nothing is kept between frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from acquire.errors import ConfigError

MIN_CONFIDENCE = 0.75  # below it, an eyelid or lashes cover a quarter of the outline: the fit is extrapolated


@dataclass(frozen=True)
class PupilDetection:
    centre_uv_px: np.ndarray  # (2,) the ellipse's centre, pixel centres at integer coordinates
    axes_px: tuple[float, float]  # full axis lengths (cv2.fitEllipse's convention)
    angle_deg: float
    confidence: float  # inlier edge rays / rays
    edge_points_px: np.ndarray  # (M, 2) the inliers

    @property
    def occluded(self) -> bool:
        return self.confidence < MIN_CONFIDENCE


def _check(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ConfigError(f"image must be a 2D uint8 (mono8) array, got {img.dtype} {img.shape}")
    if min(img.shape) < 16:
        raise ConfigError(f"image of {img.shape[1]} x {img.shape[0]} px is too small for pupil detection")
    return img


def _dark_blob(img: np.ndarray, min_area_px: float) -> tuple[np.ndarray, float, float, float] | None:
    """The first centre (centroid), the threshold, the blob's equivalent radius and the brightest the iris
    is taken to be (85 % of the way to the median: skin and sclera are brighter), or None."""
    import cv2

    # the darkest level: the minimum once blurred (sigma 2 px) beyond single noisy pixels; a percentile would
    # land in the iris when the pupil covers less of the image than it
    dark, median = float(cv2.GaussianBlur(img, (0, 0), 2.0).min()), float(np.median(img))
    if median - dark < 20:
        return None  # no dark region stands out: a closed eye, the headset off
    threshold = dark + 0.3 * (median - dark)
    mask = (img < threshold).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    best, best_score = None, 0.0
    for k in range(1, count):
        area = float(stats[k, cv2.CC_STAT_AREA])
        w, h = stats[k, cv2.CC_STAT_WIDTH], stats[k, cv2.CC_STAT_HEIGHT]
        if area < min_area_px:
            continue
        roundness = area / (np.pi / 4 * max(w, h) ** 2)  # 1 for a disc, small for a line
        if area * roundness > best_score:
            best, best_score = k, area * roundness
    if best is None:
        return None
    return (centroids[best], threshold, float(np.sqrt(stats[best, cv2.CC_STAT_AREA] / np.pi)),
            dark + 0.85 * (median - dark))


def _edge_points(img: np.ndarray, centre: np.ndarray, threshold: float, iris_max: float, max_r: float,
                 rays: int) -> np.ndarray:
    """(M, 2) sub-pixel points where the grey level first rises through ``threshold`` along each ray, kept where
    the pupil's edge is one: iris 3 px beyond it (brighter than the threshold, darker than ``iris_max``). A ray
    that meets an eyelid finds its lash line or skin there instead and gives no point."""
    from scipy.ndimage import map_coordinates

    step = 0.25
    r = np.arange(0.0, max_r, step)
    theta = np.linspace(0.0, 2 * np.pi, rays, endpoint=False)
    u = centre[0] + np.outer(np.cos(theta), r)
    v = centre[1] + np.outer(np.sin(theta), r)
    profile = map_coordinates(img, [v.ravel(), u.ravel()], order=1, mode="nearest").reshape(u.shape)
    gradient = np.gradient(profile, step, axis=1)
    window, beyond, n = int(2.0 / step), int(3.0 / step), len(r)
    above = profile >= threshold
    j0 = np.argmax(above, axis=1)  # the first sample at or above the threshold, per ray
    ok = above.any(axis=1) & (j0 > 0)
    # the steepest rise within +-2 px of that crossing
    offsets = np.arange(-window, window + 1)
    lo, hi = np.maximum(j0 - window, 1), np.minimum(j0 + window, n - 2)
    candidates = j0[:, None] + offsets[None, :]
    inside = (candidates >= lo[:, None]) & (candidates <= hi[:, None])
    k = np.arange(rays)
    g = np.where(inside, gradient[k[:, None], np.clip(candidates, 0, n - 1)], -np.inf)
    j = np.clip(candidates[k, np.argmax(g, axis=1)], 1, n - 2)
    outside = profile[k, np.minimum(j + beyond, n - 1)]
    ok &= (threshold < outside) & (outside < iris_max)
    g0, g1, g2 = (gradient[k, j + d] for d in (-1, 0, 1))
    denominator = g0 - 2 * g1 + g2
    with np.errstate(invalid="ignore", divide="ignore"):
        offset = np.where(denominator < 0, 0.5 * (g0 - g2) / denominator, 0.0)  # the parabola's peak
    radius = r[j] + step * np.clip(offset, -1.0, 1.0)
    points = np.column_stack([centre[0] + radius * np.cos(theta), centre[1] + radius * np.sin(theta)])
    return points[ok]


def _ellipse_distance_px(points: np.ndarray, ellipse) -> np.ndarray:
    """Approximate distance of points from an ellipse ((cu, cv), (a, b), angle): radial, along the line to its
    centre, in pixels."""
    (cu, cv), (a, b), angle = ellipse
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    d = points - (cu, cv)
    x, y = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    rho = np.hypot(x / (a / 2), y / (b / 2))
    return np.abs(rho - 1.0) * np.hypot(x, y) / np.maximum(rho, 1e-9)


def _outline_support(img: np.ndarray, ellipse, threshold: float, iris_max: float, samples: int = 72) -> float:
    """The share of the ellipse's outline with the pupil's edge across it: darker than ``threshold`` 1.5 px inside,
    and iris 3 px outside, brighter than ``threshold`` but darker than ``iris_max`` (the normal taken along the
    line from the centre). An eyelid's edge has a dark lash line or bright skin outside instead."""
    from scipy.ndimage import map_coordinates

    (cu, cv), (a, b), angle = ellipse
    t = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    x, y = a / 2 * np.cos(t), b / 2 * np.sin(t)
    points = np.column_stack([cu + x * c - y * s, cv + x * s + y * c])
    normals = points - (cu, cv)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-9)
    inside, outside = points - 1.5 * normals, points + 3.0 * normals
    grey = map_coordinates(img, [np.concatenate([inside[:, 1], outside[:, 1]]),
                                 np.concatenate([inside[:, 0], outside[:, 0]])], order=1, mode="nearest")
    outside = grey[samples:]
    return float(np.mean((grey[:samples] < threshold) & (outside > threshold) & (outside < iris_max)))


def _fit(points: np.ndarray, inlier_px: float, rng: np.random.Generator, iterations: int = 120,
         confidence: float = 0.999):
    """RANSAC over 5-point ellipse fits, then the fit to the best set's inliers.

    Adaptive: it stops once ``confidence`` that some sample was all inliers is reached for the best inlier share
    ``w`` so far, after ``log(1 - confidence) / log(1 - w^5)`` samples (Hartley & Zisserman, "Multiple View
    Geometry", 2nd ed., Eq. 4.18), ``iterations`` at most: a clear pupil (w ~ 1) needs a few, not 120."""
    import cv2

    best, needed, k = np.zeros(len(points), dtype=bool), iterations, 0
    while k < min(iterations, needed):
        k += 1
        sample = points[rng.choice(len(points), 5, replace=False)].astype(np.float32)
        try:
            ellipse = cv2.fitEllipse(sample)
        except cv2.error:
            continue
        if not all(np.isfinite(ellipse[1])) or min(ellipse[1]) <= 0:
            continue
        inliers = _ellipse_distance_px(points, ellipse) < inlier_px
        if inliers.sum() > best.sum():
            best = inliers
            all_inliers = (best.sum() / len(points)) ** 5
            needed = 1 if all_inliers >= 1 else np.log(1 - confidence) / np.log(1 - all_inliers)
    if best.sum() < 5:
        return None, best
    ellipse = cv2.fitEllipse(points[best].astype(np.float32))
    inliers = _ellipse_distance_px(points, ellipse) < inlier_px
    if inliers.sum() >= 5 and inliers.sum() >= best.sum():
        ellipse, best = cv2.fitEllipse(points[inliers].astype(np.float32)), inliers
    return ellipse, best


def detect_pupil(image, *, rays: int = 72, inlier_px: float = 0.75, min_area_px: float = 12.0,
                 seed: int = 0) -> PupilDetection | None:
    """The pupil in a mono8 IR eye image (module docstring), or None when no dark pupil is in it."""
    import cv2

    img = _check(image)
    opened = cv2.morphologyEx(img, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    smooth = cv2.GaussianBlur(opened, (0, 0), 1.0).astype(np.float32)
    blob = _dark_blob(smooth.astype(np.uint8), min_area_px)
    if blob is None:
        return None
    centre, threshold, radius, iris_max = blob
    rng = np.random.default_rng(seed)
    detection = None
    for _ in range(2):  # the second pass casts its rays from the first fit's centre
        points = _edge_points(smooth, centre, threshold, iris_max, max(4.0 * radius, 10.0), rays)
        if len(points) < 5:
            return detection
        ellipse, inliers = _fit(points, inlier_px, rng)
        if ellipse is None:
            return detection
        centre = np.array(ellipse[0], dtype=float)
        confidence = min(float(inliers.sum() / rays), _outline_support(smooth, ellipse, threshold, iris_max))
        detection = PupilDetection(centre, (float(ellipse[1][0]), float(ellipse[1][1])), float(ellipse[2]),
                                   confidence, points[inliers])
    return detection


def mono8(record) -> np.ndarray | None:
    """A log image record (``Image`` or ``CompressedImage``) as a mono8 array, or None for depth and unknown ones."""
    import cv2

    from acquire.messages import CompressedImage, Image, PixelEncoding

    if isinstance(record, Image):
        if record.encoding is PixelEncoding.MONO8:
            return record.pixels
        if record.encoding is PixelEncoding.RGB8:
            return cv2.cvtColor(record.pixels, cv2.COLOR_RGB2GRAY)
        return None
    if isinstance(record, CompressedImage):
        return cv2.imdecode(np.frombuffer(record.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    return None
