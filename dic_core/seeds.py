"""Initial guesses for subset registration: integer-pixel ZNCC seeds and feature-based guesses.

IC-GN converges only from a guess within a few pixels (and a few degrees) of the solution. Within
a sequence each point starts from its previous solution and failures are re-seeded by
reliability-guided propagation (see :class:`.tracking.SubsetTracker`); for the first image of a
test, or after a jump, a rotation of the specimen or a large strain, this module gives guesses:

- :func:`zncc_seed`: exhaustive integer-pixel ZNCC of one subset in a search window.
- :func:`feature_guess`: SIFT (or AKAZE) keypoints matched between the images, a robust (RANSAC)
  affine fit, and per point a local affine fit of the inlier matches nearby — a guess for every
  point that is independent of the size of the motion and of rotations up to 180 degrees.

References
----------
.. [1] Lowe, D. G. "Distinctive image features from scale-invariant keypoints." IJCV 60 (2004).
.. [2] Pan, B. "Reliability-guided digital image correlation for image deformation measurement."
       Appl. Opt. 48 (2009) 1535-1542.
.. [3] Zhou, Y., Pan, B., Chen, Y. Q. "Large deformation measurement using digital image
       correlation: a fully automated approach." Appl. Opt. 51 (2012) 7674-7683.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .interpolation import as_float_image


class GuessStatus(enum.IntEnum):
    OK = 0
    TOO_FEW_MATCHES = 1


@dataclass(frozen=True)
class FeatureGuess:
    """Feature-based initial guess.

    Attributes
    ----------
    matrix : (2, 3) global affine map reference -> deformed (x' = A @ (x, y) + t).
    params : (N, 6) affine shape parameters (u, ux, uy, v, vx, vy) per point.
    n_matches, n_inliers : int
    status : GuessStatus
    """

    matrix: np.ndarray
    params: np.ndarray
    n_matches: int
    n_inliers: int
    status: GuessStatus


def _to_uint8(image: np.ndarray) -> np.ndarray:
    img = as_float_image(image)
    lo, hi = np.percentile(img, [0.5, 99.5])
    if hi <= lo:
        hi = lo + 1.0
    return np.clip((img - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)


def _detector(method: str):
    if method == "sift":
        return cv2.SIFT.create(nfeatures=8000), cv2.NORM_L2
    if method == "akaze":
        # OpenCV 5 moved AKAZE out of the main modules (to opencv-contrib's xfeatures2d)
        create = getattr(cv2, "AKAZE_create", None)
        if create is None:
            raise ValueError(f"feature method 'akaze' is not in this OpenCV ({cv2.__version__}); "
                             "use method='sift'")
        return create(), cv2.NORM_HAMMING
    raise ValueError(f"feature method must be 'sift' or 'akaze', got {method!r}")


#: Keypoints are found on images of at most this many pixels: a bigger frame (an 18-24 Mpx DSLR
#: picture) is first averaged down by a whole factor. The guess needs to be right to a pixel or
#: two (IC-GN refines it), and the matching costs grow with the frame, not with the points.
FEATURE_MAX_PIXELS = 2_000_000


def feature_scale(shape: tuple[int, ...], max_pixels: int = FEATURE_MAX_PIXELS) -> int:
    """The whole factor by which a frame of ``shape`` is averaged down to find its keypoints."""
    pixels = int(shape[0]) * int(shape[1])
    return max(1, int(np.ceil(np.sqrt(pixels / max_pixels)))) if pixels > max_pixels else 1


def _reduced(image: np.ndarray, factor: int) -> np.ndarray:
    if factor == 1:
        return np.asarray(image)
    img = np.asarray(image)
    h, w = img.shape[0] // factor * factor, img.shape[1] // factor * factor
    return cv2.resize(img[:h, :w], (w // factor, h // factor), interpolation=cv2.INTER_AREA)


def match_features(reference: np.ndarray, image: np.ndarray, *, method: str = "sift",
                   ratio: float = 0.8, mask: np.ndarray | None = None,
                   max_pixels: int = FEATURE_MAX_PIXELS):
    """Keypoint matches (Lowe's ratio test): returns (ref_xy (M, 2), img_xy (M, 2)), in pixels
    of the full images. Images over ``max_pixels`` are averaged down by :func:`feature_scale`
    first and the keypoints scaled back (pixel centres: ``(x + 0.5) * f - 0.5``)."""
    det, norm = _detector(method)
    f = max(feature_scale(np.shape(reference), max_pixels), feature_scale(np.shape(image), max_pixels))
    m8 = None if mask is None else _reduced((np.asarray(mask) > 0).astype(np.uint8) * 255, f)
    if m8 is not None:
        m8 = np.where(m8 >= 128, 255, 0).astype(np.uint8)
    k1, d1 = det.detectAndCompute(_to_uint8(_reduced(reference, f)), m8)
    k2, d2 = det.detectAndCompute(_to_uint8(_reduced(image, f)), None)
    if d1 is None or d2 is None or len(k1) < 3 or len(k2) < 3:
        return np.zeros((0, 2)), np.zeros((0, 2))
    matcher = cv2.BFMatcher(norm)
    pairs = matcher.knnMatch(d1, d2, k=2)
    good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    a = np.array([k1[m.queryIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    b = np.array([k2[m.trainIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    return (a + 0.5) * f - 0.5, (b + 0.5) * f - 0.5


def _affine_to_params(A: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Affine shape parameters at ``pts`` of the map x' = A[:, :2] @ x + A[:, 2]."""
    mapped = pts @ A[:, :2].T + A[:, 2]
    out = np.empty((len(pts), 6))
    out[:, 0] = mapped[:, 0] - pts[:, 0]
    out[:, 3] = mapped[:, 1] - pts[:, 1]
    out[:, 1] = A[0, 0] - 1.0
    out[:, 2] = A[0, 1]
    out[:, 4] = A[1, 0]
    out[:, 5] = A[1, 1] - 1.0
    return out


def feature_guess(reference: np.ndarray, image: np.ndarray, points: np.ndarray, *,
                  method: str = "sift", local_radius: float | None = None,
                  min_local: int = 8, mask: np.ndarray | None = None,
                  ransac_threshold: float = 2.0,
                  max_pixels: int = FEATURE_MAX_PIXELS) -> FeatureGuess:
    """Initial affine guess for every point from matched keypoints.

    Parameters
    ----------
    reference, image : ndarray
        Reference and deformed images.
    points : (N, 2)
        Points of interest in the reference, px.
    method : {'sift', 'akaze'}
    local_radius : float, optional
        Radius (px) of the neighbourhood for per-point local affine fits (default: an eighth of
        the image diagonal). Points with fewer than ``min_local`` inliers nearby use the global fit.
    mask : ndarray, optional
        Reference pixels where keypoints may be detected.
    ransac_threshold : float
        RANSAC inlier distance, px (of the full image; scaled with the averaging-down factor).
    max_pixels : int
        Keypoints are found on the images averaged down to at most this size
        (:func:`match_features`): an 18 Mpx pair in 10.6 s and 1.2 GB instead of 54 s and 4.3 GB,
        the guess within 0.56 px instead of 0.21 px.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    a, b = match_features(reference, image, method=method, mask=mask, max_pixels=max_pixels)
    # keypoints of an averaged-down frame are placed to about a pixel of it: widen RANSAC to match
    ransac_threshold *= max(feature_scale(np.shape(reference), max_pixels),
                            feature_scale(np.shape(image), max_pixels))
    ident = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    if len(a) < 6:
        return FeatureGuess(ident, _affine_to_params(ident, pts), len(a), 0,
                            GuessStatus.TOO_FEW_MATCHES)
    A, inl = cv2.estimateAffine2D(a, b, method=cv2.RANSAC, ransacReprojThreshold=ransac_threshold,
                                  maxIters=4000, confidence=0.999)
    if A is None or inl is None or inl.sum() < 6:
        return FeatureGuess(ident, _affine_to_params(ident, pts), len(a), 0,
                            GuessStatus.TOO_FEW_MATCHES)
    inl = inl.ravel().astype(bool)
    ai, bi = a[inl], b[inl]
    params = _affine_to_params(A, pts)
    if local_radius is None:
        h, w = np.asarray(reference).shape[:2]
        local_radius = max(40.0, np.hypot(h, w) / 8.0)
    tree = cKDTree(ai)
    for k, near in enumerate(tree.query_ball_point(pts, r=local_radius)):
        if len(near) < min_local:
            continue
        src = ai[near]
        dst = bi[near]
        # Least squares on the inliers, centred on the point for good conditioning.
        X = np.c_[src - pts[k], np.ones(len(src))]
        sol, *_ = np.linalg.lstsq(X, dst - pts[k], rcond=None)
        if not np.isfinite(sol).all():
            continue
        L = np.c_[sol[:2].T, sol[2]]  # maps (x - p) -> x' - p
        params[k, 0], params[k, 3] = L[0, 2], L[1, 2]
        params[k, 1], params[k, 2] = L[0, 0] - 1.0, L[0, 1]
        params[k, 4], params[k, 5] = L[1, 0], L[1, 1] - 1.0
    return FeatureGuess(A, params, len(a), int(inl.sum()), GuessStatus.OK)


def zncc_seed(reference: np.ndarray, image: np.ndarray, point, *, subset_size: int = 31,
              search_radius: int = 50, expected=(0.0, 0.0)):
    """Integer-pixel displacement of one subset by exhaustive ZNCC in a window.

    Returns ``(u, v, zncc)``; ``(nan, nan, nan)`` if the window or subset leaves the image.
    """
    ref = as_float_image(reference).astype(np.float32)
    img = as_float_image(image).astype(np.float32)
    h = int(subset_size) // 2
    x0, y0 = int(round(point[0])), int(round(point[1]))
    tpl = ref[y0 - h:y0 + h + 1, x0 - h:x0 + h + 1]
    ex, ey = int(round(x0 + expected[0])), int(round(y0 + expected[1]))
    wx0, wy0 = max(ex - h - search_radius, 0), max(ey - h - search_radius, 0)
    wx1 = min(ex + h + search_radius, img.shape[1] - 1)
    wy1 = min(ey + h + search_radius, img.shape[0] - 1)
    if (tpl.shape != (2 * h + 1, 2 * h + 1) or x0 - h < 0 or y0 - h < 0
            or wx1 - wx0 < 2 * h or wy1 - wy0 < 2 * h):
        return float("nan"), float("nan"), float("nan")
    res = cv2.matchTemplate(img[wy0:wy1 + 1, wx0:wx1 + 1], tpl, cv2.TM_CCOEFF_NORMED)
    _, best, _, loc = cv2.minMaxLoc(res)
    return float(wx0 + loc[0] + h - x0), float(wy0 + loc[1] + h - y0), float(best)
