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

import numpy as np
from numba import njit

__all__ = [
    "find_span",
    "basis_ders",
    "basis_table",
    "eval_points",
    "eval_points_ders",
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


@njit(cache=True, nogil=True)
def eval_points(tu, pu, fu, tv, pv, fv, tw, pw, fw, cp, x, out):
    """Positions of scattered points: out[n] = V(x[n]); x already wrapped/clipped to the domain."""
    nfu = fu.shape[0]
    nfv = fv.shape[0]
    nfw = fw.shape[0]
    bu = np.empty((1, pu + 1))
    bv = np.empty((1, pv + 1))
    bw = np.empty((1, pw + 1))
    pm = max(pu, max(pv, pw))
    ndu = np.empty((pm + 1, pm + 1))
    a = np.empty((2, pm + 1))
    left = np.empty(pm + 1)
    right = np.empty(pm + 1)
    for n in range(x.shape[0]):
        ku = find_span(tu, pu, nfu, x[n, 0])
        kv = find_span(tv, pv, nfv, x[n, 1])
        kw = find_span(tw, pw, nfw, x[n, 2])
        basis_ders(tu, pu, ku, x[n, 0], 0, bu, ndu, a, left, right)
        basis_ders(tv, pv, kv, x[n, 1], 0, bv, ndu, a, left, right)
        basis_ders(tw, pw, kw, x[n, 2], 0, bw, ndu, a, left, right)
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for ia in range(pu + 1):
            iu = fu[ku - pu + ia]
            t0 = 0.0
            t1 = 0.0
            t2 = 0.0
            for ib in range(pv + 1):
                iv = fv[kv - pv + ib]
                r0 = 0.0
                r1 = 0.0
                r2 = 0.0
                for ic in range(pw + 1):
                    iw = fw[kw - pw + ic]
                    b = bw[0, ic]
                    r0 += b * cp[iu, iv, iw, 0]
                    r1 += b * cp[iu, iv, iw, 1]
                    r2 += b * cp[iu, iv, iw, 2]
                b = bv[0, ib]
                t0 += b * r0
                t1 += b * r1
                t2 += b * r2
            b = bu[0, ia]
            s0 += b * t0
            s1 += b * t1
            s2 += b * t2
        out[n, 0] = s0
        out[n, 1] = s1
        out[n, 2] = s2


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
