"""Virtual extensometers and virtual strain gauges: the one number per frame a UTM test needs."""
from __future__ import annotations

import numpy as np


def extensometer_strain(point_a, point_b, disp_a, disp_b) -> float:
    """Engineering strain ``(L - L0) / L0`` between two tracked points.

    Parameters
    ----------
    point_a, point_b : array_like, (2,)
        x, y of the two gauge points in the reference image, px.
    disp_a, disp_b : array_like, (2,)
        Their displacements (u, v), px. NaN displacements give NaN.

    Returns
    -------
    float
        Engineering strain along the gauge line (dimensionless; multiply by 100 for %).
    """
    a = np.asarray(point_a, dtype=np.float64)
    b = np.asarray(point_b, dtype=np.float64)
    da = np.asarray(disp_a, dtype=np.float64)
    db = np.asarray(disp_b, dtype=np.float64)
    for name, arr in (("point_a", a), ("point_b", b), ("disp_a", da), ("disp_b", db)):
        if arr.shape != (2,):
            raise ValueError(f"{name} must be a pair (x, y) / (u, v), got shape {arr.shape}")
    l0 = float(np.hypot(*(b - a)))
    if l0 == 0.0:
        raise ValueError("the two extensometer points coincide: place them a gauge length apart")
    l1 = float(np.hypot(*((b + db) - (a + da))))
    return (l1 - l0) / l0


def extensometer_points(centre, *, gauge_length: float, transverse_length: float | None = None,
                        angle_deg: float = 0.0) -> np.ndarray:
    """End points of a line extensometer (and of its transverse twin) to be tracked.

    Parameters
    ----------
    centre : (x, y)
        Middle of the gauge, px.
    gauge_length : float
        Axial gauge length L0, px.
    transverse_length : float, optional
        Length of the transverse gauge across the specimen, px (None: axial only).
    angle_deg : float
        Direction of the axial line from +x (degrees, y down: positive turns towards +y).

    Returns
    -------
    (2, 2) or (4, 2) array: axial a, axial b[, transverse a, transverse b].
    """
    if gauge_length <= 0:
        raise ValueError(f"gauge_length must be > 0 px, got {gauge_length}")
    c = np.asarray(centre, dtype=np.float64)
    t = np.deg2rad(angle_deg)
    d = np.array([np.cos(t), np.sin(t)])
    n = np.array([-d[1], d[0]])
    pts = [c - 0.5 * gauge_length * d, c + 0.5 * gauge_length * d]
    if transverse_length is not None:
        if transverse_length <= 0:
            raise ValueError(f"transverse_length must be > 0 px, got {transverse_length}")
        pts += [c - 0.5 * transverse_length * n, c + 0.5 * transverse_length * n]
    return np.array(pts)


def extensometer_strains(points, u, v) -> tuple[float, float]:
    """(axial, transverse) engineering strains of points from :func:`extensometer_points`.

    Transverse is NaN for a two-point (axial only) extensometer.
    """
    p = np.asarray(points, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    ax = extensometer_strain(p[0], p[1], (u[0], v[0]), (u[1], v[1]))
    tr = float("nan")
    if len(p) >= 4:
        tr = extensometer_strain(p[2], p[3], (u[2], v[2]), (u[3], v[3]))
    return ax, tr


def virtual_strain_gauge(points, u, v, *, inside, measure: str = "green-lagrange"):
    """Mean strain over an area: an affine displacement field fitted to the points inside.

    Parameters
    ----------
    points : (N, 2)
        Point positions in the reference image, px.
    u, v : (N,)
        Their displacements, px (NaN: not converged, left out).
    inside : (N,) bool, or an object with ``contains(x, y)`` (e.g. a ``roi.Rectangle``)
        Which points form the gauge.
    measure : {'green-lagrange', 'engineering', 'euler-almansi'}

    Returns
    -------
    (exx, eyy, exy, n_points) with exy the tensor shear component.
    """
    from .strain import strain_tensor

    p = np.asarray(points, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    sel = inside.contains(p[:, 0], p[:, 1]) if hasattr(inside, "contains") else np.asarray(inside)
    sel = sel & np.isfinite(u) & np.isfinite(v)
    if sel.sum() < 3:
        return float("nan"), float("nan"), float("nan"), int(sel.sum())
    q = p[sel]
    X = np.c_[np.ones(len(q)), q - q.mean(axis=0)]
    sol, *_ = np.linalg.lstsq(X, np.c_[u[sel], v[sel]], rcond=None)
    grad = sol[1:].T  # [[du/dx, du/dy], [dv/dx, dv/dy]]
    if np.linalg.matrix_rank(X) < 3:
        return float("nan"), float("nan"), float("nan"), int(sel.sum())
    E = strain_tensor(grad, measure)
    return float(E[0, 0]), float(E[1, 1]), float(E[0, 1]), int(sel.sum())
