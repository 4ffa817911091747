"""Compiled inner loops (numba) for the per-point work of the engine.

Only the loops that numpy cannot vectorise well live here: span search and
Cox-de Boor recursion per point, and the tensor contraction of a scattered point
with its (p+1)^3 control points. Grids go through dense 1-D basis tables and
matrix products in numpy instead (see ``_solid.py``), which is faster there.

All knot vectors here are *extended and normalised*: an open direction keeps its
knots mapped to the domain [0, 1]; a periodic direction is unrolled to an open
knot vector of ``n + 2p + 1`` knots whose ``n + p`` functions map back onto the
``n`` stored control points through ``fmap`` (see ``_basis.BSplineBasis``).
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile

import numpy as np


@contextlib.contextmanager
def one_blas_thread():
    """BLAS limited to one thread inside (a context manager, or a decorator as ``@one_blas_thread()``).

    A threaded BLAS splits its sums by the number of threads, which changes their rounding: a catalogue built
    on a machine with other cores would differ in its last bits. With one thread the results are the same on
    every machine, and the small matrices of reconstruction run faster than with threads (the BodyParts3D
    soleus took twice as long with this machine's two).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def numba_cache_folder(package_dir: str = os.path.dirname(__file__), environ=os.environ) -> str | None:
    """Where numba should cache the compiled kernels when it cannot use the package's own folder.

    numba caches next to the source and otherwise under HOME; on a read-only install without a writable
    HOME it fails at import. Then (and unless ``NUMBA_CACHE_DIR`` is set) a folder in the temporary
    directory is used. Returns that folder, or None when the defaults work.
    """
    if "NUMBA_CACHE_DIR" in environ or os.access(package_dir, os.W_OK):
        return None
    return os.path.join(tempfile.gettempdir(), f"myosolid-numba-{getattr(os, 'getuid', lambda: 0)()}")


_cache = numba_cache_folder()
if _cache:
    os.environ["NUMBA_CACHE_DIR"] = _cache

from numba import njit  # noqa: E402  (after the cache folder is settled)

__all__ = [
    "find_span",
    "find_span_lut",
    "knot_tables",
    "basis_ders",
    "basis_table",
    "point_kernels",
    "scatter_add",
    "eval_points_ders",
    "unit_projections",
    "table_evaluate",
    "banded_cholesky_solve",
]


@njit(cache=True, nogil=True)
def find_span(t, p, nfun, x):
    """Index k with t[k] <= x < t[k+1], p <= k < nfun; x at the right end gets the last non-empty span."""
    lo = p
    hi = nfun  # t[nfun] is the domain end
    if x >= t[hi]:
        k = nfun - 1
        while k > p and t[k] >= t[k + 1]:
            k -= 1
        return k
    if x <= t[lo]:
        k = p
        while k < nfun - 1 and t[k + 1] <= x:
            k += 1
        return k
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if x < t[mid]:
            hi = mid
        else:
            lo = mid
    return lo


@njit(cache=True, nogil=True, inline="always")
def find_span_lut(t, p, nfun, lut, x):
    """Span of x through a uniform lookup table over [0, 1], then a short forward walk."""
    m = lut.shape[0] - 1
    b = int(x * m)
    if b < 0:
        b = 0
    elif b > m:
        b = m
    k = lut[b]
    while k < nfun - 1 and t[k + 1] <= x:
        k += 1
    while k > p and t[k] > x:
        k -= 1  # rounding of x * m may land one bin too far
    return k


@njit(cache=True, nogil=True, inline="always")
def basis_vals(p, k, x, t, inv, out, left, right):
    """Non-zero basis values of span k (The NURBS Book A2.2) with precomputed reciprocal knot differences."""
    out[0] = 1.0
    for j in range(1, p + 1):
        left[j] = x - t[k + 1 - j]
        right[j] = t[k + j] - x
        saved = 0.0
        for r in range(j):
            temp = out[r] * inv[k, j, r]
            out[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        out[j] = saved


@njit(cache=True, nogil=True, inline="always")
def basis_vals_d1(p, k, x, t, inv, out, dout, left, right):
    """Basis values and first derivatives of span k: the derivative from the degree p - 1 values."""
    out[0] = 1.0
    for j in range(1, p + 1):
        left[j] = x - t[k + 1 - j]
        right[j] = t[k + j] - x
        if j == p:
            # dN_{i,p} = p (N_{i,p-1} / (t_{i+p} - t_i) - N_{i+1,p-1} / (t_{i+p+1} - t_{i+1}))
            prev = 0.0
            for r in range(p):
                q = p * out[r] * inv[k, p, r]
                dout[r] = prev - q
                prev = q
            dout[p] = prev
        saved = 0.0
        for r in range(j):
            temp = out[r] * inv[k, j, r]
            out[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        out[j] = saved


@njit(cache=True, nogil=True)
def knot_tables(t, p, nfun, m):
    """Lookup table of spans (m + 1 entries over [0, 1]) and reciprocal knot differences per span."""
    lut = np.empty(m + 1, dtype=np.int64)
    for b in range(m + 1):
        lut[b] = find_span(t, p, nfun, b / m)
    inv = np.zeros((nfun, p + 1, p + 1))
    for k in range(p, nfun):
        if t[k + 1] <= t[k]:
            continue
        for j in range(1, p + 1):
            for r in range(j):
                d = t[k + r + 1] - t[k + 1 - j + r]
                inv[k, j, r] = 1.0 / d
    return lut, inv


@njit(cache=True, nogil=True)
def basis_ders(t, p, k, x, nd, ders, ndu, a, left, right):
    """Non-zero basis functions of span k and their derivatives up to order nd (The NURBS Book, A2.3).

    ``ders`` has shape (nd + 1, p + 1); rows beyond order p are set to zero.
    ``ndu``, ``a``, ``left``, ``right`` are scratch arrays of shapes (p+1, p+1), (2, p+1), (p+1,), (p+1,).
    """
    ndu[0, 0] = 1.0
    for j in range(1, p + 1):
        left[j] = x - t[k + 1 - j]
        right[j] = t[k + j] - x
        saved = 0.0
        for r in range(j):
            ndu[j, r] = right[r + 1] + left[j - r]
            temp = ndu[r, j - 1] / ndu[j, r]
            ndu[r, j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j, j] = saved
    for j in range(p + 1):
        ders[0, j] = ndu[j, p]
    n = nd if nd < p else p
    for r in range(p + 1):
        s1 = 0
        s2 = 1
        a[0, 0] = 1.0
        for kk in range(1, n + 1):
            d = 0.0
            rk = r - kk
            pk = p - kk
            if r >= kk:
                a[s2, 0] = a[s1, 0] / ndu[pk + 1, rk]
                d = a[s2, 0] * ndu[rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = kk - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2, j] = (a[s1, j] - a[s1, j - 1]) / ndu[pk + 1, rk + j]
                d += a[s2, j] * ndu[rk + j, pk]
            if r <= pk:
                a[s2, kk] = -a[s1, kk - 1] / ndu[pk + 1, r]
                d += a[s2, kk] * ndu[r, pk]
            ders[kk, r] = d
            s1, s2 = s2, s1
    fac = float(p)
    for kk in range(1, n + 1):
        for j in range(p + 1):
            ders[kk, j] *= fac
        fac *= p - kk
    for kk in range(n + 1, nd + 1):
        for j in range(p + 1):
            ders[kk, j] = 0.0


@njit(cache=True, nogil=True)
def basis_table(t, p, nfun, x, nd, values, first):
    """Basis values for many points: values (nd+1, N, p+1), first (N,) index of the first non-zero function."""
    ndu = np.empty((p + 1, p + 1))
    a = np.empty((2, p + 1))
    left = np.empty(p + 1)
    right = np.empty(p + 1)
    ders = np.empty((nd + 1, p + 1))
    for i in range(x.shape[0]):
        k = find_span(t, p, nfun, x[i])
        basis_ders(t, p, k, x[i], nd, ders, ndu, a, left, right)
        first[i] = k - p
        for r in range(nd + 1):
            for j in range(p + 1):
                values[r, i, j] = ders[r, j]


@functools.cache
def point_kernels(pu: int, pv: int, pw: int):
    """Evaluation kernels specialised to one degree triple (compiled once per machine, cached on disk).

    With the degrees as compile-time constants every loop over a span's
    functions is unrolled. The kernels read the *extended* lattice ``cpx`` of
    shape (n_u + e_u, n_v + e_v, n_w + e_w, 3), where a periodic direction is
    padded with its first ``degree`` layers, so that the functions of span k are
    the consecutive layers ``k - p .. k``.

    Returns ``(evaluate, jacobian)``:
    ``evaluate(tu, lu, iu, tv, lv, iv, tw, lw, iw, cpx, x, out)`` writes positions (N, 3);
    ``jacobian(...)`` writes (N, 4, 3): the position, then dV/du, dV/dv, dV/dw.
    """
    PU, PV, PW = pu, pv, pw
    PM = max(PU, PV, PW)

    @njit(cache=True, nogil=True)
    def evaluate(tu, lu, iu_, tv, lv, iv_, tw, lw, iw_, cpx, x, out):
        nfu = cpx.shape[0]
        nfv = cpx.shape[1]
        nfw = cpx.shape[2]
        flat = cpx.reshape(-1)
        su = nfv * nfw * 3
        sv = nfw * 3
        bu = np.empty(PU + 1)
        bv = np.empty(PV + 1)
        bw = np.empty(PW + 1)
        left = np.empty(PM + 1)
        right = np.empty(PM + 1)
        for n in range(x.shape[0]):
            xu = x[n, 0]
            xv = x[n, 1]
            xw = x[n, 2]
            ku = find_span_lut(tu, PU, nfu, lu, xu)
            kv = find_span_lut(tv, PV, nfv, lv, xv)
            kw = find_span_lut(tw, PW, nfw, lw, xw)
            basis_vals(PU, ku, xu, tu, iu_, bu, left, right)
            basis_vals(PV, kv, xv, tv, iv_, bv, left, right)
            basis_vals(PW, kw, xw, tw, iw_, bw, left, right)
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            ou = (ku - PU) * su + (kv - PV) * sv + (kw - PW) * 3
            for ia in range(PU + 1):
                t0 = 0.0
                t1 = 0.0
                t2 = 0.0
                for ib in range(PV + 1):
                    o = ou + ia * su + ib * sv
                    r0 = 0.0
                    r1 = 0.0
                    r2 = 0.0
                    for ic in range(PW + 1):
                        b = bw[ic]
                        r0 += b * flat[o]
                        r1 += b * flat[o + 1]
                        r2 += b * flat[o + 2]
                        o += 3
                    b = bv[ib]
                    t0 += b * r0
                    t1 += b * r1
                    t2 += b * r2
                b = bu[ia]
                s0 += b * t0
                s1 += b * t1
                s2 += b * t2
            out[n, 0] = s0
            out[n, 1] = s1
            out[n, 2] = s2

    @njit(cache=True, nogil=True)
    def jacobian(tu, lu, iu_, tv, lv, iv_, tw, lw, iw_, cpx, x, out):
        nfu = cpx.shape[0]
        nfv = cpx.shape[1]
        nfw = cpx.shape[2]
        flat = cpx.reshape(-1)
        su = nfv * nfw * 3
        sv = nfw * 3
        bu = np.empty(PU + 1)
        bv = np.empty(PV + 1)
        bw = np.empty(PW + 1)
        du = np.empty(PU + 1)
        dv = np.empty(PV + 1)
        dw = np.empty(PW + 1)
        left = np.empty(PM + 1)
        right = np.empty(PM + 1)
        acc = np.empty((4, 3))
        tv_ = np.empty((3, 3))
        rw = np.empty((2, 3))
        for n in range(x.shape[0]):
            xu = x[n, 0]
            xv = x[n, 1]
            xw = x[n, 2]
            ku = find_span_lut(tu, PU, nfu, lu, xu)
            kv = find_span_lut(tv, PV, nfv, lv, xv)
            kw = find_span_lut(tw, PW, nfw, lw, xw)
            basis_vals_d1(PU, ku, xu, tu, iu_, bu, du, left, right)
            basis_vals_d1(PV, kv, xv, tv, iv_, bv, dv, left, right)
            basis_vals_d1(PW, kw, xw, tw, iw_, bw, dw, left, right)
            acc[:] = 0.0
            ou = (ku - PU) * su + (kv - PV) * sv + (kw - PW) * 3
            for ia in range(PU + 1):
                tv_[:] = 0.0  # rows: (Bv Bw), (Bv' Bw), (Bv Bw')
                for ib in range(PV + 1):
                    o = ou + ia * su + ib * sv
                    rw[:] = 0.0
                    for ic in range(PW + 1):
                        c0 = flat[o]
                        c1 = flat[o + 1]
                        c2 = flat[o + 2]
                        o += 3
                        b = bw[ic]
                        d = dw[ic]
                        rw[0, 0] += b * c0
                        rw[0, 1] += b * c1
                        rw[0, 2] += b * c2
                        rw[1, 0] += d * c0
                        rw[1, 1] += d * c1
                        rw[1, 2] += d * c2
                    b = bv[ib]
                    d = dv[ib]
                    for e in range(3):
                        tv_[0, e] += b * rw[0, e]
                        tv_[1, e] += d * rw[0, e]
                        tv_[2, e] += b * rw[1, e]
                b = bu[ia]
                d = du[ia]
                for e in range(3):
                    acc[0, e] += b * tv_[0, e]
                    acc[1, e] += d * tv_[0, e]
                    acc[2, e] += b * tv_[1, e]
                    acc[3, e] += b * tv_[2, e]
            for m in range(4):
                for e in range(3):
                    out[n, m, e] = acc[m, e]

    return evaluate, jacobian


@njit(cache=True, nogil=True)
def scatter_add(positions, rows, weights, delta):
    """positions[rows] += weights[:, None] * delta, in place (the incremental display update)."""
    for i in range(rows.shape[0]):
        r = rows[i]
        w = weights[i]
        positions[r, 0] += w * delta[0]
        positions[r, 1] += w * delta[1]
        positions[r, 2] += w * delta[2]


@njit(cache=True, nogil=True)
def eval_points_ders(tu, pu, fu, tv, pv, fv, tw, pw, fw, cp, x, orders, out):
    """Partial derivatives at scattered points.

    ``orders`` is (M, 3) of derivative orders per direction; out[n, m, :] is the
    corresponding partial derivative of V at x[n] (order (0, 0, 0) is the position).
    Sum factorisation per point: w first, then v, then u.
    """
    nfu = fu.shape[0]
    nfv = fv.shape[0]
    nfw = fw.shape[0]
    M = orders.shape[0]
    du = 0
    dv = 0
    dw = 0
    for m in range(M):
        du = max(du, orders[m, 0])
        dv = max(dv, orders[m, 1])
        dw = max(dw, orders[m, 2])
    bu = np.empty((du + 1, pu + 1))
    bv = np.empty((dv + 1, pv + 1))
    bw = np.empty((dw + 1, pw + 1))
    pm = max(pu, max(pv, pw))
    ndu = np.empty((pm + 1, pm + 1))
    a = np.empty((2, pm + 1))
    left = np.empty(pm + 1)
    right = np.empty(pm + 1)
    rw = np.empty((dw + 1, 3))
    tv_ = np.empty((dv + 1, dw + 1, 3))
    acc = np.empty((du + 1, dv + 1, dw + 1, 3))
    for n in range(x.shape[0]):
        ku = find_span(tu, pu, nfu, x[n, 0])
        kv = find_span(tv, pv, nfv, x[n, 1])
        kw = find_span(tw, pw, nfw, x[n, 2])
        basis_ders(tu, pu, ku, x[n, 0], du, bu, ndu, a, left, right)
        basis_ders(tv, pv, kv, x[n, 1], dv, bv, ndu, a, left, right)
        basis_ders(tw, pw, kw, x[n, 2], dw, bw, ndu, a, left, right)
        acc[:] = 0.0
        for ia in range(pu + 1):
            iu = fu[ku - pu + ia]
            tv_[:] = 0.0
            for ib in range(pv + 1):
                iv = fv[kv - pv + ib]
                rw[:] = 0.0
                for ic in range(pw + 1):
                    iw = fw[kw - pw + ic]
                    c0 = cp[iu, iv, iw, 0]
                    c1 = cp[iu, iv, iw, 1]
                    c2 = cp[iu, iv, iw, 2]
                    for r in range(dw + 1):
                        b = bw[r, ic]
                        rw[r, 0] += b * c0
                        rw[r, 1] += b * c1
                        rw[r, 2] += b * c2
                for q in range(dv + 1):
                    b = bv[q, ib]
                    for r in range(dw + 1):
                        tv_[q, r, 0] += b * rw[r, 0]
                        tv_[q, r, 1] += b * rw[r, 1]
                        tv_[q, r, 2] += b * rw[r, 2]
            for s in range(du + 1):
                b = bu[s, ia]
                for q in range(dv + 1):
                    for r in range(dw + 1):
                        acc[s, q, r, 0] += b * tv_[q, r, 0]
                        acc[s, q, r, 1] += b * tv_[q, r, 1]
                        acc[s, q, r, 2] += b * tv_[q, r, 2]
        for m in range(M):
            s = orders[m, 0]
            q = orders[m, 1]
            r = orders[m, 2]
            out[n, m, 0] = acc[s, q, r, 0]
            out[n, m, 1] = acc[s, q, r, 1]
            out[n, m, 2] = acc[s, q, r, 2]


@njit(cache=True, nogil=True)
def unit_projections(x, x_prev, a, b, rest, stiffness, damping_over_dt, out):
    """The local step of projective dynamics for Kelvin-Voigt units: ``out = A^T (k p_spring + c/dt p_damper)``.

    For unit e joining nodes a -> b, with d = x_b - x_a, n = d / |d| and d0 the
    same difference at the start of the step: the spring's projection is
    ``rest n`` (the nearest vector of its rest length) and the damper's is
    ``d - ((d - d0) . n) n`` (the nearest vector with no stretching since the
    step began). ``out`` (n_nodes, 3) is overwritten.
    """
    out[:] = 0.0
    for e in range(a.shape[0]):
        i = a[e]
        j = b[e]
        d0x = x[j, 0] - x[i, 0]
        d0y = x[j, 1] - x[i, 1]
        d0z = x[j, 2] - x[i, 2]
        ln = np.sqrt(d0x * d0x + d0y * d0y + d0z * d0z)
        if ln > 0.0:
            nx, ny, nz = d0x / ln, d0y / ln, d0z / ln
        else:   # coincident ends: keep the direction the unit had at the start of the step
            px = x_prev[j, 0] - x_prev[i, 0]
            py = x_prev[j, 1] - x_prev[i, 1]
            pz = x_prev[j, 2] - x_prev[i, 2]
            lp = np.sqrt(px * px + py * py + pz * pz)
            if lp > 0.0:
                nx, ny, nz = px / lp, py / lp, pz / lp
            else:
                nx, ny, nz = 1.0, 0.0, 0.0
        sx = d0x - (x_prev[j, 0] - x_prev[i, 0])
        sy = d0y - (x_prev[j, 1] - x_prev[i, 1])
        sz = d0z - (x_prev[j, 2] - x_prev[i, 2])
        s = sx * nx + sy * ny + sz * nz
        k = stiffness[e] * rest[e]
        c = damping_over_dt[e]
        qx = k * nx + c * (d0x - s * nx)
        qy = k * ny + c * (d0y - s * ny)
        qz = k * nz + c * (d0z - s * nz)
        out[j, 0] += qx
        out[j, 1] += qy
        out[j, 2] += qz
        out[i, 0] -= qx
        out[i, 1] -= qy
        out[i, 2] -= qz


@njit(cache=True, nogil=True)
def table_evaluate(iu, wu, iv, wv, iw, ww, cp, out):
    """Points from kept basis tables: ``out[n] = sum B_a(u_n) B_b(v_n) B_c(w_n) cp[iu[n, a], iv[n, b], iw[n, c]]``.

    The tables (indices and values of each direction's non-zero functions, from
    ``BSplineBasis.evaluate``) are computed once for fixed parameters; every call
    is only the sum factorisation (w, then v, then u).
    """
    for n in range(iu.shape[0]):
        r0 = 0.0
        r1 = 0.0
        r2 = 0.0
        for a in range(iu.shape[1]):
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for b in range(iv.shape[1]):
                t0 = 0.0
                t1 = 0.0
                t2 = 0.0
                for c in range(iw.shape[1]):
                    wgt = ww[n, c]
                    k = iw[n, c]
                    t0 += wgt * cp[iu[n, a], iv[n, b], k, 0]
                    t1 += wgt * cp[iu[n, a], iv[n, b], k, 1]
                    t2 += wgt * cp[iu[n, a], iv[n, b], k, 2]
                wgt = wv[n, b]
                s0 += wgt * t0
                s1 += wgt * t1
                s2 += wgt * t2
            wgt = wu[n, a]
            r0 += wgt * s0
            r1 += wgt * s1
            r2 += wgt * s2
        out[n, 0] = r0
        out[n, 1] = r1
        out[n, 2] = r2


@njit(cache=True, nogil=True, fastmath=True)
def banded_cholesky_solve(rows, b):
    """Solve ``U^T U x = b`` in place for a banded upper Cholesky factor, all right-hand sides in one pass.

    ``rows[j, kd + i - j] = U[i, j]`` for ``j - kd <= i <= j`` (row j holds column j of U: LAPACK's upper
    band storage, transposed so each column is contiguous); ``b`` is (n_rhs, n), overwritten by x.
    """
    n, w = rows.shape
    kd = w - 1
    for j in range(n):                       # U^T y = b, row by row of U^T (column j of U)
        lo = max(0, j - kd)
        off = kd - (j - lo)
        for c in range(b.shape[0]):
            acc = 0.0
            for r in range(j - lo):
                acc += rows[j, off + r] * b[c, lo + r]
            b[c, j] = (b[c, j] - acc) / rows[j, kd]
    for j in range(n - 1, -1, -1):           # U x = y, column by column of U
        lo = max(0, j - kd)
        off = kd - (j - lo)
        for c in range(b.shape[0]):
            xj = b[c, j] / rows[j, kd]
            b[c, j] = xj
            for r in range(j - lo):
                b[c, lo + r] -= rows[j, off + r] * xj


@njit(cache=True, nogil=True)
def ray_parity(points, tris, start, members, lo, size, nx, ny, out):
    """Parity of the crossings of a +z ray from each point with a closed triangle mesh (odd: inside).

    Triangles are binned by their (x, y) bounding boxes on a grid (``start``/``members``: CSR lists per cell,
    cell ``(i, j)`` at ``i * ny + j``); each point tests only its cell's triangles. A crossing is counted
    when the point's (x, y) lies in the triangle's projection by half-open edge rules (so a ray through a
    shared edge or vertex counts once) and the triangle lies above the point.
    """
    for n in range(points.shape[0]):
        x, y, z = points[n, 0], points[n, 1], points[n, 2]
        i = int((x - lo[0]) / size)
        j = int((y - lo[1]) / size)
        if i < 0 or j < 0 or i >= nx or j >= ny:
            out[n] = False
            continue
        c = i * ny + j
        count = 0
        for m in range(start[c], start[c + 1]):
            t = members[m]
            inside = True
            sign = 0
            for e in range(3):
                ax, ay = tris[t, e, 0], tris[t, e, 1]
                bx, by = tris[t, (e + 1) % 3, 0], tris[t, (e + 1) % 3, 1]
                cross = (bx - ax) * (y - ay) - (by - ay) * (x - ax)
                if cross == 0.0:   # on the edge's line: the edge owns the point only from one side (top-left)
                    if not (by > ay or (by == ay and bx < ax)):
                        inside = False
                        break
                    continue
                s = 1 if cross > 0.0 else -1
                if sign == 0:
                    sign = s
                elif s != sign:
                    inside = False
                    break
            if not inside or sign == 0:
                continue
            # height of the triangle's plane above (x, y)
            ux = tris[t, 1, 0] - tris[t, 0, 0]
            uy = tris[t, 1, 1] - tris[t, 0, 1]
            uz = tris[t, 1, 2] - tris[t, 0, 2]
            vx = tris[t, 2, 0] - tris[t, 0, 0]
            vy = tris[t, 2, 1] - tris[t, 0, 1]
            vz = tris[t, 2, 2] - tris[t, 0, 2]
            nxp = uy * vz - uz * vy
            nyp = uz * vx - ux * vz
            nzp = ux * vy - uy * vx
            if nzp == 0.0:
                continue
            zt = tris[t, 0, 2] - (nxp * (x - tris[t, 0, 0]) + nyp * (y - tris[t, 0, 1])) / nzp
            if zt > z:
                count += 1
        out[n] = count % 2 == 1


@njit(cache=True, nogil=True)
def polygon_parity(q, poly, out):
    """Even-odd test of 2-D points ``q`` (N, 2) against the closed polygon ``poly`` (M, 2): a +x ray from each
    point, edges counted by the half-open rule on y (a vertex on the ray counts once)."""
    m = poly.shape[0]
    for n in range(q.shape[0]):
        x, y = q[n, 0], q[n, 1]
        inside = False
        for i in range(m):
            ax, ay = poly[i, 0], poly[i, 1]
            bx, by = poly[(i + 1) % m, 0], poly[(i + 1) % m, 1]
            if (ay > y) != (by > y):
                xint = ax + (y - ay) * (bx - ax) / (by - ay)
                if x < xint:
                    inside = not inside
        out[n] = inside
