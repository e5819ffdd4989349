"""Noise floor of the current set-up from frames of a static specimen.

Good DIC practice starts every test campaign by correlating a few images of the specimen at rest:
whatever displacement and strain they show is the noise floor (camera noise, vibration, air
turbulence, lighting flicker, correlation settings). The daemon's ``check`` runs this.

References
----------
.. [1] International Digital Image Correlation Society, "A Good Practices Guide for Digital Image
       Correlation" (2018), section 5.6 "Noise floor".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .roi import RegionOfInterest, grid_points, roi_mask
from .strain import strain_at_points, vsg_size
from .tracking import PointStatus, SubsetTracker


@dataclass(frozen=True)
class NoiseFloor:
    """Noise floor figures (one-sigma).

    Attributes
    ----------
    displacement_u, displacement_v : float
        Std of u and v about each frame's mean (rigid motion removed), px, over points and frames.
    displacement : float
        Combined sqrt((su^2 + sv^2) / 2), px.
    strain_exx, strain_eyy, strain_exy : float
        Std of the strain components (dimensionless) over points and frames.
    vsg_size : float
        Virtual strain gauge size of those strains, px.
    n_frames, n_points : int
    converged_fraction : float
    rigid_motion : (n_frames - 1, 2) mean (u, v) of each frame: vibration / drift, px.
    """

    displacement_u: float
    displacement_v: float
    displacement: float
    strain_exx: float
    strain_eyy: float
    strain_exy: float
    vsg_size: float
    n_frames: int
    n_points: int
    converged_fraction: float
    rigid_motion: np.ndarray


def noise_floor(frames, *, subset_size: int = 31, step: int = 10, strain_window: int = 9,
                roi: RegionOfInterest | None = None, **tracker_options) -> NoiseFloor:
    """Displacement and strain noise floor from >= 2 frames of a static specimen.

    The first frame is the reference; every other frame is correlated with it. Each frame's
    mean displacement (rigid motion: vibration, drift) is removed before taking the std.

    Parameters
    ----------
    frames : sequence of ndarray
        Images of the static specimen, all the same shape.
    subset_size, step, strain_window : int
        Correlation and strain settings of the test.
    roi : RegionOfInterest, optional
        Where to place points (default: the whole image).
    **tracker_options
        Passed to :class:`SubsetTracker`.
    """
    frames = list(frames)
    if len(frames) < 2:
        raise ValueError("the noise floor needs at least 2 frames of the static specimen")
    ref = np.asarray(frames[0])
    pts = grid_points(ref.shape[:2], subset_size=subset_size, step=step, roi=roi)
    if len(pts) == 0:
        raise ValueError("no points of interest in the ROI: enlarge it or reduce the subset")
    mask = roi_mask(roi, ref.shape[:2]) if roi is not None and roi.exclude else None
    tr = SubsetTracker(ref, pts, subset_size=subset_size, mask=mask, **tracker_options)
    us, vs, ex, ey, exy, rigid = [], [], [], [], [], []
    n_ok = 0
    for img in frames[1:]:
        r = tr.track(img)
        ok = r.status == PointStatus.CONVERGED
        n_ok += int(ok.sum())
        u = np.where(ok, r.u, np.nan)
        v = np.where(ok, r.v, np.nan)
        mu, mv = np.nanmean(u), np.nanmean(v)
        rigid.append((mu, mv))
        us.append(u - mu)
        vs.append(v - mv)
        s = strain_at_points(pts, u, v, subset_size=subset_size, strain_window=strain_window,
                             step=float(step))
        ex.append(s.exx - np.nanmean(s.exx))
        ey.append(s.eyy - np.nanmean(s.eyy))
        exy.append(s.exy - np.nanmean(s.exy))

    def sd(a):
        return float(np.sqrt(np.nanmean(np.concatenate(a) ** 2)))

    su, sv = sd(us), sd(vs)
    return NoiseFloor(displacement_u=su, displacement_v=sv,
                      displacement=float(np.sqrt((su ** 2 + sv ** 2) / 2)), strain_exx=sd(ex),
                      strain_eyy=sd(ey), strain_exy=sd(exy),
                      vsg_size=vsg_size(strain_window=strain_window, step=step,
                                        subset_size=subset_size),
                      n_frames=len(frames), n_points=len(pts),
                      converged_fraction=n_ok / (len(pts) * (len(frames) - 1)),
                      rigid_motion=np.array(rigid))
