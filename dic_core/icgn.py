"""Inverse-compositional Gauss-Newton (IC-GN) sub-pixel registration, ZNSSD criterion.

Each point of interest owns a square subset of the reference image. IC-GN finds the shape-function
parameters ``p`` that minimise the zero-normalised sum of squared differences (ZNSSD) between the
reference subset and the deformed image sampled (by B-spline) at the warped subset positions.
Because the increment is applied to the *reference* side, the Jacobian and the Hessian depend only
on the reference: they are computed once per reference and point, and every iteration costs one
pass over the subset (sample the deformed image, accumulate six or twelve sums).

Shape functions (displacement of the subset pixel at offset ``(xi, eta)`` from the point):

- ``affine`` (first order), ``p = (u, ux, uy, v, vx, vy)``:
  ``u + ux*xi + uy*eta``;
- ``quadratic`` (second order), ``p = (u, ux, uy, uxx, uxy, uyy, v, vx, vy, vxx, vxy, vyy)``:
  ``u + ux*xi + uy*eta + uxx*xi**2/2 + uxy*xi*eta + uyy*eta**2/2``.

Second-order warps are composed and inverted in the 6x6 matrix form of Gao et al. [3].

References
----------
.. [1] Baker, S., Matthews, I. "Lucas-Kanade 20 years on: a unifying framework." IJCV 56 (2004).
.. [2] Pan, B., Li, K., Tong, W. "Fast, robust and accurate digital image correlation calculation
       without redundant computations." Exp. Mech. 53 (2013) 1277-1289.
.. [3] Gao, Y., Cheng, T., Su, Y., Xu, X., Zhang, Y., Zhang, Q. "High-efficiency and
       high-accuracy digital image correlation for three-dimensional measurement."
       Opt. Lasers Eng. 65 (2015) 73-80.
"""
from __future__ import annotations

import numba
import numpy as np

from .interpolation import cubic_row, cubic_value, quintic_row, quintic_value

#: Kernel status codes (mirrored by tracking.PointStatus).
ST_CONVERGED = 0
ST_DIVERGED = 1
ST_LOST = 2
ST_MASKED = 3
ST_LOW_CORRELATION = 4
ST_OUTSIDE_PATCH = 5  # internal: retry on the whole image

#: Parameter count per shape function.
N_PARAMS = {"translation": 6, "affine": 6, "quadratic": 12}


def restrict_to_translation(hinv: np.ndarray) -> None:
    """Turn affine inverse Hessians (N, 6, 6) into translation-only ones, in place.

    The gradient parameters then never move from their initial value (zero), which is the
    zero-order (rigid translation) shape function run by the affine kernel.
    """
    for k in range(hinv.shape[0]):
        if not np.isfinite(hinv[k]).all() or not hinv[k].any():
            continue
        H = np.linalg.inv(hinv[k])
        sub = H[np.ix_([0, 3], [0, 3])]
        hinv[k] = 0.0
        hinv[k][np.ix_([0, 3], [0, 3])] = np.linalg.inv(sub)


def check_shape_function(name: str) -> int:
    """Number of parameters of shape function ``name``; ValueError naming the choices otherwise."""
    try:
        return N_PARAMS[name]
    except KeyError:
        raise ValueError(f"shape_function must be one of {sorted(N_PARAMS)}, "
                         f"got {name!r}") from None


# --- per-reference precomputation ---------------------------------------------------------------


@numba.njit(parallel=True, cache=True)
def precompute_reference(F, Fx, Fy, M, cx, cy, dx, dy, half, npar, fm, df, hinv, sj, sjf, ok):
    """Per point: subset mean ``fm``, norm ``df``, inverse Hessian, sums of J and J*(f-fm).

    ``M`` is a uint8 mask of usable reference pixels (1) — pixels with 0 are left out of the
    subset (holes, notches). ``ok[k]`` is 0 for usable points, else a status code.
    """
    rows, cols = F.shape
    n_pts = cx.size
    for k in numba.prange(n_pts):
        x0 = cx[k]
        y0 = cy[k]
        ok[k] = ST_CONVERGED
        if x0 - half < 0 or y0 - half < 0 or x0 + half > cols - 1 or y0 + half > rows - 1:
            ok[k] = ST_LOST
            continue
        if M[y0, x0] == 0:
            ok[k] = ST_MASKED
            continue
        n = 0
        s = 0.0
        for j in range(-half, half + 1):
            for i in range(-half, half + 1):
                if M[y0 + j, x0 + i]:
                    n += 1
                    s += F[y0 + j, x0 + i]
        if n < npar * 4:
            ok[k] = ST_MASKED
            continue
        m = s / n
        H = np.zeros((npar, npar))
        J = np.empty(npar)
        s2 = 0.0
        for q in range(npar):
            sj[k, q] = 0.0
            sjf[k, q] = 0.0
        for j in range(-half, half + 1):
            eta = j - dy[k]
            for i in range(-half, half + 1):
                if not M[y0 + j, x0 + i]:
                    continue
                xi = i - dx[k]
                f = F[y0 + j, x0 + i] - m
                gx = Fx[y0 + j, x0 + i]
                gy = Fy[y0 + j, x0 + i]
                s2 += f * f
                if npar == 6:
                    J[0] = gx
                    J[1] = gx * xi
                    J[2] = gx * eta
                    J[3] = gy
                    J[4] = gy * xi
                    J[5] = gy * eta
                else:
                    J[0] = gx
                    J[1] = gx * xi
                    J[2] = gx * eta
                    J[3] = 0.5 * gx * xi * xi
                    J[4] = gx * xi * eta
                    J[5] = 0.5 * gx * eta * eta
                    J[6] = gy
                    J[7] = gy * xi
                    J[8] = gy * eta
                    J[9] = 0.5 * gy * xi * xi
                    J[10] = gy * xi * eta
                    J[11] = 0.5 * gy * eta * eta
                for a in range(npar):
                    sj[k, a] += J[a]
                    sjf[k, a] += J[a] * f
                    for b in range(a, npar):
                        H[a, b] += J[a] * J[b]
        for a in range(npar):
            for b in range(a):
                H[a, b] = H[b, a]
        fm[k] = m
        df[k] = np.sqrt(s2)
        if s2 <= 1e-9 * n:
            ok[k] = ST_DIVERGED  # a flat subset: no pattern to correlate
            continue
        # Scale-invariant conditioning check before inverting.
        d = np.sqrt(np.diag(H))
        Hs = H / np.outer(d, d)
        if np.linalg.cond(Hs) > 1e10:
            ok[k] = ST_DIVERGED
            continue
        hinv[k] = np.linalg.inv(H)


# --- warps --------------------------------------------------------------------------------------


@numba.njit(inline="always", cache=True)
def _affine_matrix(p, W):
    W[0, 0] = 1.0 + p[1]
    W[0, 1] = p[2]
    W[0, 2] = p[0]
    W[1, 0] = p[4]
    W[1, 1] = 1.0 + p[5]
    W[1, 2] = p[3]
    W[2, 0] = 0.0
    W[2, 1] = 0.0
    W[2, 2] = 1.0


@numba.njit(cache=True)
def _trunc_product(A, B, out):
    # Coefficients, in the basis (xi^2, xi*eta, eta^2, xi, eta, 1), of the product of two
    # quadratic polynomials truncated to degree 2.
    out[0] = A[3] * B[3] + A[5] * B[0] + A[0] * B[5]
    out[1] = A[3] * B[4] + A[4] * B[3] + A[5] * B[1] + A[1] * B[5]
    out[2] = A[4] * B[4] + A[5] * B[2] + A[2] * B[5]
    out[3] = A[5] * B[3] + A[3] * B[5]
    out[4] = A[5] * B[4] + A[4] * B[5]
    out[5] = A[5] * B[5]


@numba.njit(cache=True)
def _quadratic_matrix(p, W):
    A = np.empty(6)
    B = np.empty(6)
    A[0] = 0.5 * p[3]
    A[1] = p[4]
    A[2] = 0.5 * p[5]
    A[3] = 1.0 + p[1]
    A[4] = p[2]
    A[5] = p[0]
    B[0] = 0.5 * p[9]
    B[1] = p[10]
    B[2] = 0.5 * p[11]
    B[3] = p[7]
    B[4] = 1.0 + p[8]
    B[5] = p[6]
    row = np.empty(6)
    _trunc_product(A, A, row)
    W[0, :] = row
    _trunc_product(A, B, row)
    W[1, :] = row
    _trunc_product(B, B, row)
    W[2, :] = row
    W[3, :] = A
    W[4, :] = B
    W[5, :] = 0.0
    W[5, 5] = 1.0


@numba.njit(cache=True)
def _quadratic_params(W, p):
    p[0] = W[3, 5]
    p[1] = W[3, 3] - 1.0
    p[2] = W[3, 4]
    p[3] = 2.0 * W[3, 0]
    p[4] = W[3, 1]
    p[5] = 2.0 * W[3, 2]
    p[6] = W[4, 5]
    p[7] = W[4, 3]
    p[8] = W[4, 4] - 1.0
    p[9] = 2.0 * W[4, 0]
    p[10] = W[4, 1]
    p[11] = 2.0 * W[4, 2]


@numba.njit(cache=True)
def _compose_inverse(p, dp, npar):
    """p <- p o dp^-1 (the IC-GN update)."""
    if npar == 6:
        W = np.empty((3, 3))
        D = np.empty((3, 3))
        _affine_matrix(p, W)
        _affine_matrix(dp, D)
        a = D[0, 0]
        b = D[0, 1]
        c = D[1, 0]
        d = D[1, 1]
        det = a * d - b * c
        if det == 0.0:
            return False
        ia = d / det
        ib = -b / det
        ic = -c / det
        id_ = a / det
        tx = -(ia * D[0, 2] + ib * D[1, 2])
        ty = -(ic * D[0, 2] + id_ * D[1, 2])
        n00 = W[0, 0] * ia + W[0, 1] * ic
        n01 = W[0, 0] * ib + W[0, 1] * id_
        n02 = W[0, 0] * tx + W[0, 1] * ty + W[0, 2]
        n10 = W[1, 0] * ia + W[1, 1] * ic
        n11 = W[1, 0] * ib + W[1, 1] * id_
        n12 = W[1, 0] * tx + W[1, 1] * ty + W[1, 2]
        p[0] = n02
        p[1] = n00 - 1.0
        p[2] = n01
        p[3] = n12
        p[4] = n10
        p[5] = n11 - 1.0
        return True
    W = np.empty((6, 6))
    D = np.empty((6, 6))
    _quadratic_matrix(p, W)
    _quadratic_matrix(dp, D)
    if abs(np.linalg.det(D)) < 1e-12:
        return False
    N = W @ np.linalg.inv(D)
    _quadratic_params(N, p)
    return True


# --- the registration kernel -------------------------------------------------------------------

_ORDER_TAGS = {3: np.zeros(1), 5: np.zeros((1, 1))}
_NPAR_TAGS = {6: np.zeros(1), 12: np.zeros((1, 1))}


def icgn_track(F, Fx, Fy, M, C, pidx, pbox, rows, cols, order, cx, cy, dx, dy, half, npar, fm,
               df, hinv, sj, sjf, ok, active, p, max_iter, tol, zncc, iters, status, sigma_res):
    """Register every active point; ``p`` (N, npar) holds the initial guesses and is updated.

    ``C`` (P, h, w) holds padded B-spline coefficients of the deformed image: either one array for
    the whole image (P = 1) or one patch per point. Point k uses patch ``pidx[k]`` whose pixel
    (0, 0) is image pixel ``pbox[pidx[k], 0:2]`` (x, y) and whose accurate region, in image
    coordinates, is ``pbox[pidx[k], 2:6]`` (xmin, ymin, xmax, ymax). A subset leaving the image
    (``rows`` x ``cols``) is LOST; one leaving its patch's accurate region gets ST_OUTSIDE_PATCH
    (the caller retries it on the whole image). Results: ``zncc``, ``iters``, ``status`` (ST_*
    codes) and ``sigma_res`` (std of the intensity residual).
    """
    # Below ~4 points per thread the parallel launch costs more than it saves.
    kernel = _icgn_kernel if int(np.count_nonzero(active)) > 8 else _icgn_kernel_serial
    kernel(F, Fx, Fy, M, C, pidx, pbox, rows, cols, _ORDER_TAGS[order], cx, cy, dx, dy,
           half, _NPAR_TAGS[npar], fm, df, hinv, sj, sjf, ok, active, p, max_iter, tol,
           zncc, iters, status, sigma_res)



@numba.njit(parallel=True, cache=True)
def _icgn_kernel(F, Fx, Fy, M, C, pidx, pbox, rows, cols, order_tag, cx, cy, dx, dy, half,
                 npar_tag, fm, df, hinv, sj, sjf, ok, active, p, max_iter, tol, zncc, iters,
                 status, sigma_res):
    """Compiled body of :func:`icgn_track`, parallel over points."""
    _icgn_body(F, Fx, Fy, M, C, pidx, pbox, rows, cols, order_tag, cx, cy, dx, dy, half,
               npar_tag, fm, df, hinv, sj, sjf, ok, active, p, max_iter, tol, zncc, iters,
               status, sigma_res)


@numba.njit(cache=True)
def _icgn_kernel_serial(F, Fx, Fy, M, C, pidx, pbox, rows, cols, order_tag, cx, cy, dx, dy, half,
                        npar_tag, fm, df, hinv, sj, sjf, ok, active, p, max_iter, tol, zncc,
                        iters, status, sigma_res):
    """The same on the calling thread: for a handful of points waking a worker thread costs
    more than the work (milliseconds on a busy machine)."""
    _icgn_body(F, Fx, Fy, M, C, pidx, pbox, rows, cols, order_tag, cx, cy, dx, dy, half,
               npar_tag, fm, df, hinv, sj, sjf, ok, active, p, max_iter, tol, zncc, iters,
               status, sigma_res)


@numba.njit(inline="always", cache=True)
def _icgn_body(F, Fx, Fy, M, C, pidx, pbox, rows, cols, order_tag, cx, cy, dx, dy, half,
               npar_tag, fm, df, hinv, sj, sjf, ok, active, p, max_iter, tol, zncc, iters,
               status, sigma_res):
    # The spline order and the parameter count are encoded in the *types* (ndim) of two tag
    # arrays, so that numba compiles (and caches) one specialised kernel per combination with
    # the branches below folded away.
    order = 3 if order_tag.ndim == 1 else 5
    npar = 6 if npar_tag.ndim == 1 else 12
    for k in numba.prange(cx.size):
        if not active[k]:
            continue
        if ok[k] != ST_CONVERGED:
            status[k] = ok[k]
            zncc[k] = np.nan
            iters[k] = 0
            continue
        x0 = cx[k]
        y0 = cy[k]
        ddx = dx[k]
        ddy = dy[k]
        Ck = C[pidx[k]]
        box = pbox[pidx[k]]
        ox = box[0]
        oy = box[1]
        bx0 = max(box[2], 0.0)
        by0 = max(box[3], 0.0)
        bx1 = min(box[4], cols - 1.0)
        by1 = min(box[5], rows - 1.0)
        pk = p[k].copy()
        nrow = 2 * half + 1
        grow = np.empty(nrow)
        wbuf = np.empty((12, nrow))
        ibuf = np.empty((2, nrow), dtype=np.int64)
        dp = np.empty(npar)
        sJg = np.empty(npar)
        st = ST_DIVERGED
        zn = np.nan
        it = 0
        res = np.nan
        while it < max_iter:
            it += 1
            for q in range(npar):
                sJg[q] = 0.0
            # Scalar accumulators for the affine case keep the hot loop in registers.
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            s4 = 0.0
            s5 = 0.0
            sg = 0.0
            sg2 = 0.0
            sfg = 0.0
            n = 0
            lost = False
            for j in range(-half, half + 1):
                eta = j - ddy
                if npar == 6:
                    # Affine: the row maps to a segment; check its ends, sample it in one go.
                    xa = x0 - half + pk[0] + pk[1] * (-half - ddx) + pk[2] * eta
                    ya = y0 + j + pk[3] + pk[4] * (-half - ddx) + pk[5] * eta
                    stx = 1.0 + pk[1]
                    sty = pk[4]
                    xb = xa + (nrow - 1) * stx
                    yb = ya + (nrow - 1) * sty
                    if not (min(xa, xb) >= bx0 and max(xa, xb) <= bx1 and min(ya, yb) >= by0
                            and max(ya, yb) <= by1):
                        lost = True
                        break
                    if order == 3:
                        cubic_row(Ck, xa - ox, stx, ya - oy, sty, nrow, grow, wbuf, ibuf)
                    else:
                        quintic_row(Ck, xa - ox, stx, ya - oy, sty, nrow, grow, wbuf, ibuf)
                    for q in range(nrow):
                        if not M[y0 + j, x0 + q - half]:
                            continue
                        xi = q - half - ddx
                        g = grow[q]
                        f = F[y0 + j, x0 + q - half]
                        n += 1
                        sg += g
                        sg2 += g * g
                        sfg += f * g
                        a = Fx[y0 + j, x0 + q - half] * g
                        b = Fy[y0 + j, x0 + q - half] * g
                        s0 += a
                        s1 += a * xi
                        s2 += a * eta
                        s3 += b
                        s4 += b * xi
                        s5 += b * eta
                    continue
                # Quadratic: pixel by pixel.
                for i in range(-half, half + 1):
                    if not M[y0 + j, x0 + i]:
                        continue
                    xi = i - ddx
                    x = (x0 + i + pk[0] + pk[1] * xi + pk[2] * eta + 0.5 * pk[3] * xi * xi
                         + pk[4] * xi * eta + 0.5 * pk[5] * eta * eta)
                    y = (y0 + j + pk[6] + pk[7] * xi + pk[8] * eta + 0.5 * pk[9] * xi * xi
                         + pk[10] * xi * eta + 0.5 * pk[11] * eta * eta)
                    if not (x >= bx0 and x <= bx1 and y >= by0 and y <= by1):
                        lost = True
                        break
                    if order == 3:
                        g = cubic_value(Ck, x - ox, y - oy)
                    else:
                        g = quintic_value(Ck, x - ox, y - oy)
                    f = F[y0 + j, x0 + i]
                    n += 1
                    sg += g
                    sg2 += g * g
                    sfg += f * g
                    a = Fx[y0 + j, x0 + i] * g
                    b = Fy[y0 + j, x0 + i] * g
                    hx2 = 0.5 * xi * xi
                    hxe = xi * eta
                    he2 = 0.5 * eta * eta
                    sJg[0] += a
                    sJg[1] += a * xi
                    sJg[2] += a * eta
                    sJg[3] += a * hx2
                    sJg[4] += a * hxe
                    sJg[5] += a * he2
                    sJg[6] += b
                    sJg[7] += b * xi
                    sJg[8] += b * eta
                    sJg[9] += b * hx2
                    sJg[10] += b * hxe
                    sJg[11] += b * he2
                if lost:
                    break
            if npar == 6:
                sJg[0] = s0
                sJg[1] = s1
                sJg[2] = s2
                sJg[3] = s3
                sJg[4] = s4
                sJg[5] = s5
            if lost:
                st = ST_LOST
                if bx1 < cols - 1.0 or by1 < rows - 1.0 or bx0 > 0.0 or by0 > 0.0:
                    st = ST_OUTSIDE_PATCH  # maybe still inside the image: caller decides
                break
            gm = sg / n
            dg2 = sg2 - n * gm * gm
            if not dg2 > 1e-9 * n:
                st = ST_DIVERGED
                break
            dg = np.sqrt(dg2)
            kk = df[k] / dg
            zn = (sfg - n * fm[k] * gm) / (df[k] * dg)
            # Residual r_i = (f_i - fm) - kk (g_i - gm): sum of squares = df^2 * 2 (1 - ZNCC).
            res = np.sqrt(max(0.0, 2.0 * (1.0 - zn)) * df[k] * df[k] / max(1, n - npar))
            # b = sum J^T r, expanded so that one pass over the subset suffices.
            norm2 = 0.0
            for a_ in range(npar):
                acc = 0.0
                for b_ in range(npar):
                    bb = sjf[k, b_] - kk * (sJg[b_] - gm * sj[k, b_])
                    acc += hinv[k, a_, b_] * bb
                dp[a_] = -acc
            if not _compose_inverse(pk, dp, npar):
                st = ST_DIVERGED
                break
            # Convergence measured as the largest motion the increment gives a subset corner.
            if npar == 6:
                norm2 = (dp[0] * dp[0] + dp[3] * dp[3]
                         + (dp[1] * dp[1] + dp[2] * dp[2] + dp[4] * dp[4] + dp[5] * dp[5])
                         * half * half)
            else:
                h2 = half * half
                norm2 = (dp[0] * dp[0] + dp[6] * dp[6]
                         + (dp[1] ** 2 + dp[2] ** 2 + dp[7] ** 2 + dp[8] ** 2) * h2
                         + (0.25 * dp[3] ** 2 + dp[4] ** 2 + 0.25 * dp[5] ** 2
                            + 0.25 * dp[9] ** 2 + dp[10] ** 2 + 0.25 * dp[11] ** 2) * h2 * h2)
            if not np.isfinite(norm2) or norm2 > 1e6:
                st = ST_DIVERGED
                break
            if norm2 < tol * tol:
                st = ST_CONVERGED
                break
            if it >= 10 and zn < 0.5:
                break  # hopeless start: leave it to the re-seeding instead of iterating on
        for q in range(npar):
            p[k, q] = pk[q]
        zncc[k] = zn
        iters[k] = it
        status[k] = st
        sigma_res[k] = res
