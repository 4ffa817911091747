"""Display through precomputed basis tables: boundary tessellation and incremental update.

A :class:`BasisTable` holds, for a fixed set of parameter points, every non-zero
product ``B_i(u) B_j(v) B_k(w)`` as a sparse matrix, so the positions are one
sparse product with the control points, and moving one control point changes
only the rows of its column (the incremental update of the original method).

A :class:`BoundaryTessellation` is the watertight triangle mesh of a solid's
boundary at a fixed resolution: vertices are the nodes of the (u, v, w) grid on
the boundary faces, shared along edges, one per seam node and one per axis node.
Its full update contracts the lattice with dense 1-D tables face by face (and
can do so for a batch of lattices at once); its incremental update goes through
the basis table.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ._errors import ParameterError, ShapeError
from ._kernels import scatter_add, table_evaluate
from ._solid import BSplineSolid, grid_contract
from ._typing import ArrayLike, FloatArray, IntArray

__all__ = ["PointTable", "LayeredTables", "BasisTable", "BoundaryTessellation"]


# Fewest points per layer for which the layered evaluation beats the point sums (measured on the catalogue's
# compartments: 1,260 points per layer 2.3x faster, 350 on a par, 175 slower).
_LAYER_POINTS = 1000


class PointTable:
    """A solid's basis functions kept at fixed parameters: the points of any lattice on its bases, fast.

    Each direction's non-zero functions at the parameters (indices and values) are computed once; every
    :meth:`evaluate` is then only the sum factorisation over each point's (p+1)^3 control points, with no
    span search or basis recursion: what display (the tessellation) and nesting (a child's samples in its
    parent) need every frame.

    With ``grid`` (the points are a lattice of that shape, C order), two structures are found and used:
    parameters that form a tensor grid (each parameter direction varies along one lattice axis) are
    evaluated by three dense 1-D contractions; parameters that form a tensor grid on each layer of one
    lattice axis (one parameter direction varies only across layers, the other two each along one more
    axis, as the catalogue's compartments do) by one contraction per layer and two small matrix products.
    Otherwise, and without ``grid``, point by point.
    """

    def __init__(self, solid: BSplineSolid, params: ArrayLike, *, grid: tuple | None = None) -> None:
        x = np.asarray(params, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ShapeError(f"params: got shape {x.shape}; need (N, 3)")
        self.shape = solid.shape
        self.directions = tuple(b.evaluate(x[:, a]) for a, b in enumerate(solid.bases))   # (values, indices)
        self._tables = tuple(np.ascontiguousarray(t) for (vals, idx) in self.directions for t in (idx, vals[0]))
        self.n_points = x.shape[0]
        self.structure = "points"
        # grid: (axis_of, tables): parameter direction a varies along lattice axis axis_of[a], with
        # tables[a][i] its basis row at lattice index i; layers: see LayeredTables
        self.grid_tables: tuple | None = None
        self.layers: LayeredTables | None = None
        if grid is not None and int(np.prod(grid)) == self.n_points:
            self._find_structure(solid, x.reshape(*grid, 3))

    def _find_structure(self, solid: BSplineSolid, p: FloatArray) -> None:
        deps = [frozenset(ax for ax in range(3) if p.shape[ax] > 1 and np.any(np.diff(p[..., a], axis=ax) != 0))
                for a in range(3)]
        bases = solid.bases
        if all(len(d) <= 1 for d in deps) and len(set().union(*deps)) == sum(len(d) for d in deps):
            # a tensor grid: direction a varies along lattice axis ax(a) (or not at all)
            free = iter(sorted(set(range(3)) - set().union(*deps)))
            axis_of = [next(iter(d)) if d else next(free) for d in deps]
            tabs = []
            for a in range(3):
                line = np.moveaxis(p[..., a], axis_of[a], 0).reshape(p.shape[axis_of[a]], -1)[:, 0]
                tabs.append(bases[a].dense(line))
            self.structure = "grid"
            self.grid_tables = (axis_of, tabs)
            return
        for a0 in range(3):
            if len(deps[a0]) > 1:
                continue
            rest = [a for a in range(3) if a != a0]
            k0_options = deps[a0] or (frozenset.intersection(*(deps[a] for a in rest)) & frozenset(range(3)))
            for k0 in sorted(k0_options):
                own = [deps[a] - {k0} for a in rest]
                if not all(len(o) <= 1 for o in own) or (own[0] and own[0] == own[1]):
                    continue
                others = [ax for ax in range(3) if ax != k0]
                free = iter(sorted(set(others) - set().union(*own)))
                ax_of = [next(iter(o)) if o else next(free) for o in own]
                sub = [others.index(ax) for ax in ax_of]
                rows, t1, t2 = [], [], []
                for layer in range(p.shape[k0]):
                    q = np.take(p, layer, axis=k0)                 # (the two other axes, in order, 3)
                    rows.append(bases[a0].dense(np.array([q.reshape(-1, 3)[0, a0]]))[0])
                    t1.append(bases[rest[0]].dense(np.moveaxis(q[..., rest[0]], sub[0], 0)[:, 0]))
                    t2.append(bases[rest[1]].dense(np.moveaxis(q[..., rest[1]], sub[1], 0)[:, 0]))
                self.layers = LayeredTables(a0, tuple(rest), k0, tuple(ax_of), np.array(rows), np.array(t1),
                                            np.array(t2), p.shape[:3])
                if p[..., 0].size >= _LAYER_POINTS * p.shape[k0]:
                    self.structure = "layers"   # large layers: the per-layer products beat the point sums
                return

    def evaluate(self, control_points: ArrayLike, out: FloatArray | None = None) -> FloatArray:
        """Points (N, 3) of a lattice of the table's shape (into ``out`` if given)."""
        cp = np.ascontiguousarray(control_points, dtype=np.float64)
        if cp.shape != (*self.shape, 3):
            raise ShapeError(f"control points: got shape {cp.shape}; need {(*self.shape, 3)}")
        if out is None:
            out = np.empty((self.n_points, 3))
        if self.structure == "grid" and self.grid_tables is not None:
            axis_of, tabs = self.grid_tables
            g = grid_contract(tabs[0], tabs[1], tabs[2], cp)        # (n_u', n_v', n_w', 3) in parameter order
            out.reshape(*(g.shape[axis_of.index(ax)] for ax in range(3)), 3)[...] = np.moveaxis(
                g, (0, 1, 2), tuple(axis_of))
        elif self.structure == "layers" and self.layers is not None:
            lay = self.layers
            out.reshape(*lay.shape, 3)[...] = lay.lattice_order(lay.apply(cp, lay.t1, lay.t2))
        else:
            iu, wu, iv, wv, iw, ww = self._tables
            table_evaluate(iu, wu, iv, wv, iw, ww, cp, out)
        return out


@dataclass(frozen=True)
class LayeredTables:
    """Points that form a tensor grid on each layer of one lattice axis, as kept tables.

    Layer ``l`` (index ``l`` along lattice axis ``layer_axis``) has one value of parameter direction
    ``a0`` (``rows[l]``: its basis row) and a tensor grid of the other two directions ``rest``, whose
    values run along lattice axes ``axes[0]`` (table ``t1[l]``) and ``axes[1]`` (``t2[l]``). Then the
    points of a lattice ``C`` on layer ``l`` are ``t1[l] (rows[l] . C) t2[l]^T``.
    """

    a0: int
    rest: tuple
    layer_axis: int
    axes: tuple
    rows: FloatArray      # (L, n_a0)
    t1: FloatArray        # (L, m1, n_rest0)
    t2: FloatArray        # (L, m2, n_rest1)
    shape: tuple          # the points' lattice shape

    def apply(self, cp: FloatArray, t1: FloatArray, t2: FloatArray) -> FloatArray:
        """``t1[l] (rows[l] . C) t2[l]^T`` for every layer, (L, m1, m2, 3), in three batched products (the two
        table products in the order with fewer operations)."""
        lat = np.moveaxis(cp, (self.a0, self.rest[0], self.rest[1]), (0, 1, 2))
        n0, n1, n2 = lat.shape[:3]
        nl, m1, m2 = self.rows.shape[0], t1.shape[1], t2.shape[1]
        surf = (self.rows @ lat.reshape(n0, -1)).reshape(nl, n1, n2, 3)          # (L, n_rest0, n_rest1, 3)
        if m1 * n1 * n2 + m2 * n2 * m1 <= m2 * n2 * n1 + m1 * n1 * m2:
            x = np.matmul(t1, surf.reshape(nl, n1, -1)).reshape(nl, m1, n2, 3)   # rest0 first
            x = np.ascontiguousarray(x.transpose(0, 2, 1, 3)).reshape(nl, n2, -1)
            y = np.matmul(t2, x).reshape(nl, m2, m1, 3)
            return y.transpose(0, 2, 1, 3)
        x = np.ascontiguousarray(surf.transpose(0, 2, 1, 3)).reshape(nl, n2, -1)  # rest1 first
        x = np.matmul(t2, x).reshape(nl, m2, n1, 3)
        x = np.ascontiguousarray(x.transpose(0, 2, 1, 3)).reshape(nl, n1, -1)
        return np.matmul(t1, x).reshape(nl, m1, m2, 3)

    def lattice_order(self, y: FloatArray) -> FloatArray:
        """Layer results (L, m1, m2, 3) (or with the layer index replaced) rearranged to the lattice's axes."""
        return np.moveaxis(y, (0, 1, 2), (self.layer_axis, self.axes[0], self.axes[1]))


class BasisTable:
    """Pre-evaluated basis products of a solid's bases at fixed parameters, with the columns kept too.

    Parameters
    ----------
    solid : BSplineSolid
        Supplies the bases (its control points are not stored).
    params : array_like, shape (N, 3)

    Attributes
    ----------
    matrix : scipy.sparse.csr_array, shape (N, n_u * n_v * n_w)
        ``positions = matrix @ control_points.reshape(-1, 3)``.
    points : PointTable
        The same functions, for whole evaluations.
    """

    def __init__(self, solid: BSplineSolid, params: ArrayLike) -> None:
        self.points = PointTable(solid, params)
        self.shape = solid.shape
        nu, nv, nw = self.shape
        (vu, iu), (vv, iv), (vw, iw) = self.points.directions
        vu, vv, vw = vu[0], vv[0], vw[0]
        n = self.points.n_points
        weights = (vu[:, :, None, None] * vv[:, None, :, None] * vw[:, None, None, :]).reshape(n, -1)
        flat = ((iu[:, :, None, None] * nv + iv[:, None, :, None]) * nw + iw[:, None, None, :]).reshape(n, -1)
        k = weights.shape[1]
        self.matrix = scipy.sparse.csr_array((weights.ravel(), flat.ravel(), np.arange(0, n * k + 1, k)),
                                             shape=(n, nu * nv * nw))
        self.matrix.sum_duplicates()
        csc = self.matrix.tocsc()
        self._col_ptr, self._col_rows, self._col_vals = csc.indptr, csc.indices, csc.data

    @property
    def n_points(self) -> int:
        return self.matrix.shape[0]

    def evaluate(self, control_points: ArrayLike) -> FloatArray:
        """Positions for a control lattice of the table's shape, (N, 3)."""
        return self.points.evaluate(control_points)

    def column(self, index) -> tuple[IntArray, FloatArray]:
        """Rows touched by control point ``index`` (i, j, k) and their weights."""
        i, j, k = index
        q = (i * self.shape[1] + j) * self.shape[2] + k
        lo, hi = self._col_ptr[q], self._col_ptr[q + 1]
        return self._col_rows[lo:hi], self._col_vals[lo:hi]

    def update(self, positions: FloatArray, index, delta: ArrayLike) -> IntArray:
        """Add the effect of moving control point ``index`` by ``delta`` to ``positions`` in place.

        Returns the indices of the rows that changed.
        """
        rows, vals = self.column(index)
        scatter_add(positions, rows, vals, np.asarray(delta, dtype=np.float64))
        return rows


_FACE_AXES = {"u": 0, "v": 1, "w": 2}


class BoundaryTessellation:
    """Watertight, outward-wound triangle mesh of a solid's boundary, kept up to date.

    Parameters
    ----------
    solid : BSplineSolid
    resolution : int or sequence of 3 int
        Segments along u, v and w.

    Attributes
    ----------
    params : ndarray, shape (n_vertices, 3)
        Parameters of every vertex.
    faces : ndarray of int, shape (n_triangles, 3)
    positions : ndarray, shape (n_vertices, 3)
    """

    def __init__(self, solid: BSplineSolid, resolution=32) -> None:
        res = resolution if isinstance(resolution, (list, tuple)) else (resolution,) * 3
        if len(res) != 3:
            raise ParameterError(f"resolution: got {len(res)} entries; need 1 or 3")
        res = tuple(operator.index(r) for r in res)
        if min(res) < 1:
            raise ParameterError(f"resolution: got {res}; need at least 1 segment per direction")
        self.solid = solid
        self.resolution = res
        per = solid.periodic
        if per[1] and res[1] < 3:
            raise ParameterError(f"resolution in v (periodic): got {res[1]}; need at least 3")
        counts = [r if p else r + 1 for r, p in zip(res, per, strict=True)]
        grids = [np.arange(c) / r for c, r in zip(counts, res, strict=True)]
        node = np.full(counts, -1, dtype=np.int64)
        faces = solid.boundary_faces()
        on = np.zeros(counts, dtype=bool)
        for f in faces:
            sl: list[slice | int] = [slice(None)] * 3
            sl[_FACE_AXES[f[0]]] = 0 if f[1] == "0" else counts[_FACE_AXES[f[0]]] - 1
            on[tuple(sl)] = True
        node[on] = np.arange(int(on.sum()))
        if solid.topology == "cylinder":
            node[0] = np.where(on[0], node[0, :1], -1)  # one vertex per axis node
        tris = []
        self._face_nodes = {}
        for f in faces:
            a = _FACE_AXES[f[0]]
            e1, e2 = (a + 1) % 3, (a + 2) % 3
            side = 0 if f[1] == "0" else counts[a] - 1
            ids = np.moveaxis(node, (a, e1, e2), (0, 1, 2))[side]  # (c_e1, c_e2)
            self._face_nodes[f] = (a, side, ids)
            n1, n2 = ids.shape
            i1 = np.arange(n1 if per[e1] else n1 - 1)
            i2 = np.arange(n2 if per[e2] else n2 - 1)
            j1, j2 = np.meshgrid(i1, i2, indexing="ij")
            k1, k2 = (j1 + 1) % n1, (j2 + 1) % n2
            va, vb, vc, vd = ids[j1, j2], ids[k1, j2], ids[k1, k2], ids[j1, k2]
            t = np.concatenate([np.stack([va, vb, vc], -1).reshape(-1, 3), np.stack([va, vc, vd], -1).reshape(-1, 3)])
            if f[1] == "0":
                t = t[:, ::-1]
            tris.append(t)
        tri = np.concatenate(tris)
        keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
        tri = tri[keep]
        # Number the vertices face by face: each belongs to the first face that holds it,
        # so a face's own vertices are one contiguous block (written in one pass).
        remap = np.full(int(on.sum()), -1, dtype=np.int64)
        params, self._face_blocks = [], {}
        start = 0
        for f in faces:
            a, side, ids = self._face_nodes[f]
            flat = ids.ravel()
            pos = np.flatnonzero(flat >= 0)
            uniq, first = np.unique(flat[pos], return_index=True)
            new = remap[uniq] < 0
            owned = np.sort(pos[first[new]])
            remap[flat[owned]] = start + np.arange(owned.size)
            e1, e2 = (a + 1) % 3, (a + 2) % 3
            g1, g2 = np.unravel_index(owned, ids.shape)
            p = np.empty((owned.size, 3))
            p[:, a] = grids[a][side]
            p[:, e1] = grids[e1][g1]
            p[:, e2] = grids[e2][g2]
            params.append(p)
            self._face_blocks[f] = (a, side, slice(start, start + owned.size), owned)
            start += owned.size
        self.params = np.concatenate(params)
        orient = 1.0 if solid.signed_volume() >= 0 else -1.0
        self.faces = remap[tri] if orient > 0 else remap[tri][:, ::-1]
        self._tables = {}
        for f, (a, side, _, _) in self._face_blocks.items():
            e1, e2 = (a + 1) % 3, (a + 2) % 3
            self._tables[f] = (solid.bases[a].dense(grids[a][side:side + 1])[0],
                               solid.bases[e1].dense(grids[e1]), solid.bases[e2].dense(grids[e2]))
        self._control_points = np.array(solid.control_points)
        self.positions = self.full_positions(self._control_points)
        self._table: BasisTable | None = None

    @property
    def basis_table(self) -> BasisTable:
        """The sparse basis table of the vertices (built on first use)."""
        if self._table is None:
            self._table = BasisTable(self.solid, self.params)
        return self._table

    @property
    def control_points(self) -> FloatArray:
        return self._control_points

    _FACE_SUBSCRIPTS = {0: "i,bijkd->jkbd", 1: "j,bijkd->kibd", 2: "k,bijkd->ijbd"}

    def batch_buffer(self, n_lattices: int = 1) -> FloatArray:
        """A reusable vertex-major buffer for :meth:`full_positions` (shape (n_vertices, 3 * n_lattices))."""
        return np.empty((self.params.shape[0], 3 * operator.index(n_lattices)))

    def full_positions(self, control_points: ArrayLike, *, out: FloatArray | None = None) -> FloatArray:
        """Vertex positions for a lattice, or a batch of lattices (..., n_u, n_v, n_w, 3) -> (..., n_vertices, 3).

        Face by face: the lattice is reduced to the face's control net (one pass
        over the data), then contracted with the two dense 1-D tables of the face
        (sum factorisation), with a batch laid side by side as extra columns so
        each step is one large matrix product. The batched result is a view of a
        (n_vertices, batch, 3) array.

        ``out``, from :meth:`batch_buffer`, is reused instead of allocating (an
        animation loop should pass the same buffer every frame).
        """
        cp = np.asarray(control_points, dtype=np.float64)
        batch = cp.shape[:-4]
        lat = cp.reshape(-1, *cp.shape[-4:])
        nb = lat.shape[0]
        if out is None:
            out = self.batch_buffer(nb)
        elif out.shape != (self.params.shape[0], nb * 3) or out.dtype != np.float64:
            raise ShapeError(f"out: got {out.shape}; need {(self.params.shape[0], nb * 3)} float64 "
                             "(see batch_buffer)")
        for f, (a, _side, block, owned) in self._face_blocks.items():
            row, b1, b2 = self._tables[f]
            net = np.einsum(self._FACE_SUBSCRIPTS[a], row, lat)          # (n_e1, n_e2, batch, 3)
            n1, n2 = net.shape[:2]
            x = (b1 @ net.reshape(n1, -1)).reshape(b1.shape[0], n2, nb * 3)
            y = np.matmul(b2, x)                                          # (R1, R2, batch*3)
            np.take(y.reshape(-1, nb * 3), owned, axis=0, out=out[block])
        if not batch:
            return out
        per_solid = np.moveaxis(out.reshape(-1, nb, 3), 1, 0)
        return per_solid if len(batch) == 1 else per_solid.reshape(*batch, -1, 3)

    def retessellate(self, control_points: ArrayLike | None = None) -> FloatArray:
        """Recompute every vertex from (new) control points."""
        if control_points is not None:
            cp = np.asarray(control_points, dtype=np.float64)
            if cp.shape != self._control_points.shape:
                raise ShapeError(f"control points: got shape {cp.shape}; need {self._control_points.shape}")
            self._control_points = np.array(cp)
        self.positions = self.full_positions(self._control_points)
        return self.positions

    def move_control_point(self, index, new_position: ArrayLike) -> IntArray:
        """Move one control point and update only the vertices it influences; returns their indices."""
        i, j, k = (operator.index(x) for x in index)
        new = np.asarray(new_position, dtype=np.float64)
        old = self._control_points[i, j, k]
        delta = new - old
        old[...] = new
        return self.basis_table.update(self.positions, (i, j, k), delta)

    def current_solid(self) -> BSplineSolid:
        """The solid with the tessellation's current control points."""
        return self.solid.with_control_points(self._control_points)

    def mesh(self):
        """The current mesh as a ``trimesh.Trimesh`` (no vertex merging or reordering)."""
        import trimesh
        return trimesh.Trimesh(vertices=self.positions.copy(), faces=self.faces.copy(), process=False)
