"""Inversion of the map (x -> (u, v, w)) and nesting of solids inside solids.

:func:`invert` finds parameters of points inside a solid: a start from a KD-tree
over a parameter grid, then damped Newton (Levenberg-Marquardt) steps, with the
periodic seam wrapped and the domain's walls respected; the collapsed axis,
where dV/dv vanishes, is handled by the damping. Points outside are flagged,
not forced.

:func:`embed` stores a child solid in its parent's (u, v, w) space — its control
points, or its sample points (then refitted) — so that the child follows any
deformation of the parent; :func:`nested_solid` rebuilds the child from a
(deformed) parent, and :func:`update_nested` does so along chains of links.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ._document import Muscle, NestingLink
from ._errors import MyosolidError, ParameterError, ShapeError
from ._fit import Fit
from ._solid import BSplineSolid, grid_contract
from ._tessellate import LayeredTables, PointTable
from ._typing import ArrayLike, FloatArray

__all__ = ["invert", "invert_on_face", "embed", "nested_solid", "update_nested", "Nesting", "kept_fit", "CommonPoints",
           "link_common_points"]

def _start_tree(solid: BSplineSolid, per_span: int = 3):
    hit = solid.derived.get("inversion_tree")
    if hit is not None:
        return hit
    grids = []
    for b in solid.bases:
        br = b.breakpoints
        g = (br[:-1, None] + (br[1:] - br[:-1])[:, None] * (np.arange(per_span) / per_span)).ravel()
        if not b.periodic:
            g = np.concatenate([g, [1.0]])
        grids.append(g)
    if solid.topology == "cylinder":
        grids[0] = np.maximum(grids[0], 0.25 * grids[0][1])  # no starts on the axis, where v is arbitrary
    pts = solid.evaluate_grid(*grids).reshape(-1, 3)
    params = np.stack(np.meshgrid(*grids, indexing="ij"), -1).reshape(-1, 3)
    tree = (cKDTree(pts), params)
    solid.derived["inversion_tree"] = tree  # kept with the solid: its control points never change
    return tree


def _span_boxes(solid: BSplineSolid) -> tuple[FloatArray, FloatArray]:
    """Bounding boxes (lo, hi), each (B, 3), of every window of consecutive control points along v and w (all of
    u), widened by the inversion tolerance; kept with the solid (its control points never change)."""
    boxes = solid.derived.get("span_boxes")
    if boxes is not None:
        return boxes
    c = solid.control_points
    lo, hi = c.min(axis=0), c.max(axis=0)                     # (n_v, n_w, 3): all of u
    for ax, (b, deg) in enumerate(zip(solid.bases[1:], solid.degree[1:], strict=True)):
        n = lo.shape[ax]
        starts = range(n) if b.periodic else range(max(n - deg, 1))
        idx = [np.arange(s, s + deg + 1) % n if b.periodic else np.arange(s, min(s + deg + 1, n)) for s in starts]
        lo = np.stack([np.take(lo, i, axis=ax).min(axis=ax) for i in idx], axis=ax)
        hi = np.stack([np.take(hi, i, axis=ax).max(axis=ax) for i in idx], axis=ax)
    tol = solid.tolerances.inversion
    boxes = solid.derived["span_boxes"] = (lo.reshape(-1, 3) - tol, hi.reshape(-1, 3) + tol)
    return boxes


def may_contain(solid: BSplineSolid, points: ArrayLike) -> np.ndarray:
    """Points that :func:`invert` may find inside the solid: within its inversion tolerance of the box of some
    window of consecutive control points along v and w. Each span of a B-spline solid lies in the convex hull
    of its control points, and those lie in such a window, so a point outside every box is outside the solid
    (and is not worth inverting)."""
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = _span_boxes(solid)
    chunk = max(1, 4_000_000 // len(lo))                      # at most about 12 MB of comparisons at a time
    out = np.zeros(len(x), dtype=bool)
    for s in range(0, len(x), chunk):
        q = x[s:s + chunk, None, :]
        out[s:s + chunk] = np.any(np.all((q >= lo) & (q <= hi), axis=2), axis=1)
    return out


def invert(solid: BSplineSolid, points: ArrayLike, *, tol: float | None = None, max_iter: int = 60,
           candidates: int = 8) -> tuple[FloatArray, np.ndarray]:
    """Parameters (u, v, w) of points inside a solid.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    tol : float, optional
        Distance (mm) under which a point counts as recovered (default: ``solid.tolerances.inversion``).
    candidates : int
        Starting points tried (the nearest grid nodes), for points the first
        start does not bring in.

    Returns
    -------
    params : ndarray, shape (N, 3)
        The best parameters found (for a point outside: the nearest point of the
        solid's domain reached by the iteration).
    converged : ndarray of bool, shape (N,)
        True where ``|V(params) - point| <= tol``; points outside are False.
    """
    q = np.asarray(points, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3:
        raise ShapeError(f"points: got shape {q.shape}; need (N, 3)")
    if not np.all(np.isfinite(q)):
        raise ShapeError("points: need finite coordinates")
    tree, grid = _start_tree(solid)
    k = min(candidates, len(grid))
    _, idx = tree.query(q, k=k)
    idx = np.asarray(idx).reshape(len(q), k)
    params = grid[idx[:, 0]].copy()
    per = np.array(solid.periodic)
    tol = solid.tolerances.inversion if tol is None else float(tol)
    best, res = _levenberg_marquardt(solid, q, params, tol, max_iter, per)
    for c in range(1, k):
        todo = np.flatnonzero(res > tol)
        if not todo.size:
            break
        p2, r2 = _levenberg_marquardt(solid, q[todo], grid[idx[todo, c]].copy(), tol, max_iter, per)
        better = r2 < res[todo]
        best[todo[better]] = p2[better]
        res[todo[better]] = r2[better]
    return best, res <= tol


def _levenberg_marquardt(solid, q, p, tol, max_iter, per):
    cyl = solid.topology == "cylinder"
    lam = np.full(len(q), 1e-3)
    x, J = solid.position_and_jacobian(p)
    r = x - q
    err = np.linalg.norm(r, axis=1)
    active = err > tol
    for _ in range(max_iter):
        if not np.any(active):
            break
        a = np.flatnonzero(active)
        Ja, ra = J[a], r[a]
        jtj = np.einsum("nki,nkj->nij", Ja, Ja)
        g = np.einsum("nki,nk->ni", Ja, ra)
        scale = np.trace(jtj, axis1=1, axis2=2) / 3.0 + 1e-300
        damp = lam[a, None, None] * (np.einsum("nii->ni", jtj)[:, :, None] * np.eye(3) + 1e-12 * scale[:, None, None]
                                      * np.eye(3))
        step = -np.linalg.solve(jtj + damp, g[..., None])[..., 0]
        trial = p[a] + step
        if cyl:
            # through the axis: (-u, v) continues as (u, v + 1/2) on the other side
            through = trial[:, 0] < 0
            trial[through, 0] *= -1.0
            trial[through, 1] += 0.5
        trial[:, ~per] = np.clip(trial[:, ~per], 0.0, 1.0)
        trial[:, per] %= 1.0
        xt, Jt = solid.position_and_jacobian(trial)
        rt = xt - q[a]
        et = np.linalg.norm(rt, axis=1)
        ok = et < err[a]
        acc = a[ok]
        p[acc], x[acc], J[acc], r[acc], err[acc] = trial[ok], xt[ok], Jt[ok], rt[ok], et[ok]
        lam[acc] = np.maximum(lam[acc] * 0.1, 1e-12)
        lam[a[~ok]] *= 10.0
        stalled = a[~ok][lam[a[~ok]] > 1e8]
        active[acc[err[acc] <= tol]] = False
        active[stalled] = False
    return p, err


def invert_on_face(solid: BSplineSolid, points: ArrayLike, w: float, iters: int = 30) -> FloatArray:
    """Parameters ``(u, v, w)`` of points on (or next to) one of a solid's end caps, ``w`` fixed.

    :func:`invert` gives the start; Gauss-Newton then moves ``(u, v)`` within the face, ``u`` kept in
    [0, 1] and ``v`` taken periodic, so a point just outside the face gets the nearest point of its rim.
    Returns ``params``, shape (N, 3); ``|V(params) - point|`` says how far each point is from the face.
    """
    q = np.asarray(points, dtype=np.float64)
    params, _ = invert(solid, q)
    params[:, 2] = w
    for _ in range(iters):
        x, jac = solid.position_and_jacobian(params)
        r = x - q
        j2 = jac[:, :, :2]
        jtj = np.einsum("nki,nkj->nij", j2, j2) + 1e-12 * np.eye(2)
        jtr = np.einsum("nki,nk->ni", j2, r)
        delta = np.linalg.solve(jtj, jtr[..., None])[..., 0]
        params[:, 0] = np.clip(params[:, 0] - delta[:, 0], 0.0, 1.0)
        params[:, 1] = (params[:, 1] - delta[:, 1]) % 1.0
        if np.abs(delta).max(initial=0.0) < 1e-14:
            break
    return params


def embed(child: BSplineSolid, parent: BSplineSolid, *, stores: str = "control_points", child_id: str = "child",
          parent_id: str = "parent", tol: float | None = None) -> NestingLink:
    """Store a child solid in its parent's (u, v, w) space.

    Parameters
    ----------
    stores : {"control_points", "sample_points"}
        Locate the child's control points (they must lie inside the parent) or
        the child's fit samples (they lie on the child, so inside a parent that
        contains it); the latter is refitted when the parent moves.
    tol : float, optional
        Distance (mm) within which each stored point must be recovered (default: the parent's
        ``tolerances.inversion``).

    Raises
    ------
    MyosolidError
        ``NESTING_OUTSIDE`` if some stored points are not inside the parent.
    """
    if stores == "control_points":
        pts = child.control_points.reshape(-1, 3)
        shape = child.control_points.shape
    elif stores == "sample_points":
        fit = Fit.for_solid(child)
        pts = child.evaluate(fit.sample_parameters)
        shape = (fit.n_samples, 3)
    else:
        raise ParameterError(f"stores: got {stores!r}; need 'control_points' or 'sample_points'")
    params, ok = invert(parent, pts, tol=tol)
    if not np.all(ok):
        raise MyosolidError(f"{int((~ok).sum())} of {len(ok)} {stores.replace('_', ' ')} of the child lie outside "
                            "the parent" + (" (control points can lie outside a solid they shape; try "
                                            "stores='sample_points')" if stores == "control_points" else ""),
                            code="NESTING_OUTSIDE")
    return NestingLink(child_id, parent_id, stores, params.reshape(shape))


def kept_fit(solid: BSplineSolid) -> Fit:
    """The factorised fit of a solid's lattice, built once and kept with the solid."""
    fit = solid.derived.get("fit")
    if fit is None:
        fit = solid.derived["fit"] = Fit.for_solid(solid)
    return fit


def nested_solid(link: NestingLink, parent: BSplineSolid, child: BSplineSolid) -> BSplineSolid:
    """The child as carried by a (deformed) parent; ``child`` supplies the lattice (and fit) of the child.

    The child's fit is factorised once and kept with ``child`` (pass the same rest child every time); an
    animation that updates many children per frame keeps their tables too (:class:`Nesting`).
    """
    pts = parent.evaluate(link.parameters.reshape(-1, 3))
    return _carried(link, pts, child)


def _carried(link: NestingLink, pts: FloatArray, child: BSplineSolid) -> BSplineSolid:
    if link.stores == "control_points":
        cp = pts.reshape(child.control_points.shape)
        if child.topology == "cylinder":
            cp[0] = cp[0].mean(axis=0, keepdims=True)
        return BSplineSolid.from_bases(child.bases, cp, child.topology)
    return kept_fit(child).solid(pts)


def update_nested(muscle: Muscle, deformed: dict[str, BSplineSolid]) -> dict[str, BSplineSolid]:
    """Propagate deformed solids to every solid nested in them, along chains of links.

    Returns the new solid of every solid that changed (the given ones and their descendants). For
    repeated updates (an animation) build a :class:`Nesting` once and call its ``update``.
    """
    out = dict(deformed)
    children: dict[str, list[NestingLink]] = {}
    for link in muscle.nesting:
        children.setdefault(link.parent, []).append(link)
    queue = list(deformed)
    while queue:
        pid = queue.pop(0)
        for link in children.get(pid, []):
            out[link.child] = nested_solid(link, out[pid], muscle.solids[link.child].solid)
            queue.append(link.child)
    return out


class Nesting:
    """Nesting links and common points of a muscle, with everything an update needs kept: one table per link
    (the parent's basis functions at the stored parameters) and one factorised fit per child.

    Parameters
    ----------
    muscle : Muscle
        Supplies the links and the rest solids (their lattices).
    common : sequence of (str, str, CommonPoints), optional
        ``(a, b, points)``: after ``a`` moves, ``b``'s shared samples move with it and ``b`` is refitted
        (:func:`link_common_points`), in the same update.

    The muscle's own ``links`` (format 1.1: a branched muscle's trunk ``a`` and branch ``b``) are carried
    too: after ``a`` moves, ``b``'s samples at the link's ``b_parameters`` go to ``V_a(a_parameters)`` and
    ``b`` is refitted, so the parts stay joined.

    ``update({id: solid})`` returns the new solid of every solid that changed, each solid updated once,
    parents before children; without links it equals :func:`update_nested` (a test checks it to 1e-9 mm).
    A linked ``b`` given in ``update`` keeps its given shape except at the common points, which go to
    ``a``'s, so linked parts never come apart. A ``b`` of several links (a branch joined at both its ends)
    is refitted once, with every moving ``a``'s common points, after all of them.
    """

    def __init__(self, muscle: Muscle, common=()) -> None:
        self.solids = {k: v.solid for k, v in muscle.solids.items()}
        self._next: dict[str, list] = {}
        self._joined_parents: dict[str, list[str]] = {}
        groups: dict[tuple, list] = {}
        for link in muscle.nesting:
            parent, child = self.solids[link.parent], self.solids[link.child]
            grid = child.shape if link.stores == "sample_points" else None
            table = PointTable(parent, link.parameters.reshape(-1, 3), grid=grid)
            if link.stores == "sample_points" and table.layers is not None and child.topology != "cylinder":
                # the child's refit (a Kronecker product of three 1-D inverses) folded into the layer tables:
                # its control points come straight from the parent's, with no samples in between; children of
                # one parent with the same layout and lattice are carried together in one batched product
                lay = table.layers
                key = (link.parent, lay.a0, lay.rest, lay.layer_axis, lay.axes, lay.t1.shape, lay.t2.shape,
                       child.bases, child.topology)
                groups.setdefault(key, []).append((link, child, lay))
            elif (link.stores == "sample_points" and child.topology == parent.topology == "cylinder"
                  and table.grid_tables is not None and list(table.grid_tables[0]) == [0, 1, 2]
                  and np.array_equal(table.grid_tables[1][0][0], np.eye(parent.shape[0])[0])):
                # a cylinder in its parent's (u, v, w), its axis on the parent's: the refit folded into the
                # grid tables, with the axis rule (the mean of the axis copies) applied exactly as a rank-one
                # correction while the parent's axis copies are one point
                tu, tv, tw = table.grid_tables[1]
                iu, iv, iw = kept_fit(child).inverses
                r = tv.sum(axis=1)
                folded = (iu @ tu, iv @ tv, iw @ tw, iu[:, 0], iv @ (r - r.mean()), float(r.mean()), tw, iw)
                self._next.setdefault(link.parent, []).append(("cylinder", link, table, child, folded))
            else:
                self._next.setdefault(link.parent, []).append(("link", link, table, child))
        for key, members in groups.items():
            inv = [kept_fit(m[1]) for m in members][0].inverses      # equal bases: one refit for the group
            lay = members[0][2]
            rows = np.concatenate([m[2].rows for m in members])
            t1 = np.concatenate([inv[lay.axes[0]] @ m[2].t1 for m in members])
            t2 = np.concatenate([inv[lay.axes[1]] @ m[2].t2 for m in members])
            stacked = LayeredTables(lay.a0, lay.rest, lay.layer_axis, lay.axes, rows, t1, t2, lay.shape)
            self._next.setdefault(key[0], []).append(("layers", [(m[0], m[1]) for m in members], stacked, t1, t2,
                                                       inv[lay.layer_axis], lay))
        for joined in getattr(muscle, "links", []):
            fb = kept_fit(self.solids[joined.b])
            where = {tuple(p): i for i, p in enumerate(fb.sample_parameters.tolist())}
            found = [where.get(tuple(p)) for p in np.asarray(joined.b_parameters).tolist()]
            if any(r is None for r in found):
                raise ParameterError(f"link {joined.a} -> {joined.b}: its b_parameters are not all sample parameters "
                                     f"of {joined.b!r} (at the maxima of its basis functions), so it cannot be "
                                     "carried by a refit")
            tables = (PointTable(self.solids[joined.a], np.asarray(joined.a_parameters)),
                      PointTable(self.solids[joined.b], fb.sample_parameters))
            self._next.setdefault(joined.a, []).append(("joined", joined.b, np.array(found, dtype=np.int64), tables))
            self._joined_parents.setdefault(joined.b, []).append(joined.a)
        for a, b, points in common:
            for name in (a, b):
                if name not in self.solids:
                    raise ParameterError(f"common points: no solid {name!r}")
            fa, fb = kept_fit(self.solids[a]), kept_fit(self.solids[b])
            tables = (PointTable(self.solids[a], fa.sample_parameters),
                      PointTable(self.solids[b], fb.sample_parameters))
            self._next.setdefault(a, []).append(("common", b, points, tables))

    @property
    def carried(self) -> list[str]:
        """The solids an update can move besides the ones given (children along links, common-point partners)."""
        names = {c for pid in self._next for c in self._children(pid)}
        return sorted(names)

    def _children(self, pid: str) -> list[str]:
        names: list[str] = []
        for kind, *rest in self._next.get(pid, []):
            if kind in ("link", "cylinder"):
                names.append(rest[0].child)
            elif kind == "layers":
                names.extend(link.child for link, _ in rest[0])
            else:
                names.append(rest[0])
        return names

    def update(self, deformed: dict[str, BSplineSolid]) -> dict[str, BSplineSolid]:
        out = dict(deformed)
        queue = list(deformed)
        changing = set(deformed)       # what the update moves: the given solids and all they carry
        frontier = list(deformed)
        while frontier:
            for c in self._children(frontier.pop()):
                if c not in changing:
                    changing.add(c)
                    frontier.append(c)
        # a part joined to several that move (a branch between two joins) is refitted once, after all of them
        waiting = {b: {a for a in parents if a in changing} for b, parents in self._joined_parents.items()}
        pending: dict[str, FloatArray] = {}
        for a, items in self._next.items():     # a linked b moved alone: its common points stay a's
            if a in changing:
                continue
            for kind, *rest in items:
                if kind == "joined" and rest[0] in deformed:
                    b, rows, (ta, tb) = rest
                    samples_b = tb.evaluate(out[b].control_points)
                    samples_b[rows] = ta.evaluate(self.solids[a].control_points)
                    out[b] = kept_fit(self.solids[b]).solid(samples_b)
        while queue:
            pid = queue.pop(0)
            for kind, *rest in self._next.get(pid, []):
                if kind == "layers":
                    members, stacked, t1, t2, inv_layers, lay = rest
                    todo = [i for i, (link, _) in enumerate(members) if link.child not in out]
                    if not todo:
                        continue
                    nl = lay.rows.shape[0]
                    y = stacked.apply(out[pid].control_points, t1, t2)                   # (G L, m1, m2, 3)
                    y = np.matmul(inv_layers, np.ascontiguousarray(y).reshape(len(members), nl, -1))
                    for i in todo:
                        link, child = members[i]
                        cp = lay.lattice_order(y[i].reshape(nl, t1.shape[1], t2.shape[1], 3))   # refit along layers
                        out[link.child] = BSplineSolid.from_bases(child.bases, np.ascontiguousarray(cp),
                                                                  child.topology)
                        queue.append(link.child)
                elif kind in ("link", "cylinder"):
                    link, table, child = rest[:3]
                    if link.child in out:
                        continue
                    cp_p = out[pid].control_points
                    if kind == "cylinder" and np.all(cp_p[0] == cp_p[0, :1]):
                        a0, a1, a2, iu0, ivr, mean_r, tw, iw = rest[3]
                        cp = grid_contract(a0, a1, a2, cp_p)               # the refit of the grid's points
                        axis = iw @ (tw @ cp_p[0, 0])                       # the axis row of the carried axis
                        cp -= iu0[:, None, None, None] * ivr[None, :, None, None] * axis[None, None]
                        cp[0] = mean_r * axis[None]
                        out[link.child] = BSplineSolid.from_bases(child.bases, cp, child.topology)
                    else:
                        out[link.child] = _carried(link, table.evaluate(cp_p), child)
                    queue.append(link.child)
                elif kind == "joined":
                    b, rows, (ta, tb) = rest
                    if b in out and b not in deformed and b not in pending:
                        continue
                    # a branch given too keeps its own shape except at the common points, which are its parents'
                    if b not in pending:
                        pending[b] = tb.evaluate(out.get(b, self.solids[b]).control_points)
                    pending[b][rows] = ta.evaluate(out[pid].control_points)
                    waiting[b].discard(pid)
                    if waiting[b]:
                        continue
                    out[b] = kept_fit(self.solids[b]).solid(pending.pop(b))
                    queue.append(b)
                else:
                    b, points, (ta, tb) = rest
                    if b in out:
                        continue
                    samples_b = points.carry(ta.evaluate(out[pid].control_points),
                                             tb.evaluate(self.solids[b].control_points))
                    out[b] = kept_fit(self.solids[b]).solid(samples_b)
                    queue.append(b)
        return out


class CommonPoints:
    """Samples two solids share (an attachment, a shared tendon): they move as one.

    Attributes
    ----------
    pairs : ndarray of int, shape (P, 2)
        Sample index in the first solid's fit and in the second's.
    """

    def __init__(self, pairs: np.ndarray) -> None:
        self.pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)

    def carry(self, samples_a: ArrayLike, samples_b: ArrayLike) -> FloatArray:
        """The second solid's samples with the shared ones moved to where the first solid's are now."""
        b = np.array(samples_b, dtype=np.float64)
        b[self.pairs[:, 1]] = np.asarray(samples_a, dtype=np.float64)[self.pairs[:, 0]]
        return b


def link_common_points(samples_a: ArrayLike, samples_b: ArrayLike, *, tol: float = 1e-6) -> CommonPoints:
    """Pair the samples of two solids that coincide (within ``tol`` mm), e.g. along a shared face.

    After the first solid deforms, ``link.carry(new_a, samples_b)`` moves the
    shared samples of the second, which is then refitted (``Fit.solid``).
    """
    a = np.asarray(samples_a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(samples_b, dtype=np.float64).reshape(-1, 3)
    d, idx = cKDTree(a).query(b, distance_upper_bound=tol)
    hit = np.flatnonzero(np.isfinite(d))
    if not hit.size:
        raise MyosolidError(f"the two solids share no sample points within {tol} mm", code="NO_COMMON_POINTS")
    return CommonPoints(np.stack([idx[hit], hit], -1))
