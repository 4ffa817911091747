"""Volumetric meshes from the (u, v, w) grid: hexahedra along the fibres, wedges at the axis, tetrahedra.

The grid of a solid at resolution (r_u, r_v, r_w) is a structured mesh aligned
with the fibres: cell (i, j, k) spans [u_i, u_i+1] x [v_j, v_j+1] x [w_k, w_k+1].
On a cylinder the cells touching the axis are wedges (their axis edge is one
node per w). The tetrahedral version splits every hexahedron into six and every
wedge into three, with positive volume.

Cells are held in one canonical, positive numbering (that of Gmsh, Abaqus and
FEBio; :data:`NODE_ORDER` gives the permutation into each format's own, VTK's
wedge being the one that differs) and checked with :mod:`._elements`.

:func:`muscle_mesh` is what exports write. By default it meshes each root solid
(one that is nested in no other) as one conforming body, refined per solid
until every element is positive and the mesh volume is within ``tol`` of the
solid's exact volume: the grid is bisected where elements invert (so its lines
need not be uniform) and made finer along one direction where the volume is off.
Each element carries the fibre group and fibre direction of the nested
compartment that holds its centre (found by inverting the centre into the
compartments, deepest first); elements in no compartment carry the body's own
direction and group (``whole`` if it has none).
With ``solids=[...]`` the named solids are meshed as separate bodies, each with
its own group and direction (they may overlap: the caller asked for them).

Cell data: ``fiber`` (unit), ``cross_fiber`` (unit, orthogonal to the fibre),
``fibre_group`` and ``solid_id`` (integers, names in ``groups`` and ``solids``:
``solid_id`` is the region's solid), ``body`` (index in ``bodies``) and
``grid_cell``. Point data: ``uvw`` and ``fiber`` (of the body). Node sets
``origin`` (w = 0) and ``insertion`` (w = 1), and ``<body>_origin``,
``<body>_insertion``. Cells are grouped by type, then ordered body by body, then k, j, i (w slowest).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from ._elements import element_quality
from ._errors import MyosolidError, ParameterError
from ._solid import BSplineSolid

__all__ = ["VolumeMesh", "volume_mesh", "muscle_mesh", "roots", "MeshSummary", "NODE_ORDER", "in_format",
           "DEFAULT_RESOLUTION", "VOLUME_TOLERANCE", "check_volume_tolerance"]

DEFAULT_RESOLUTION = (4, 24, 16)
VOLUME_TOLERANCE = 0.005          # |mesh volume / exact volume - 1| an export accepts by default
MAX_VOLUME_TOLERANCE = 0.1        # the most a caller may ask to accept
MAX_CELLS = 400_000               # per body, while refining

# Hexahedron: bottom quad at w_k counter-clockwise seen from +w, then the top one.
_HEX = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
# six tetrahedra of a hexahedron around its diagonal 0-6, each positively oriented
_HEX_TETS = [(0, 1, 2, 6), (0, 2, 3, 6), (0, 3, 7, 6), (0, 7, 4, 6), (0, 4, 5, 6), (0, 5, 1, 6)]
# a wedge at the axis: nodes (axis k, (1,j,k), (1,j+1,k), axis k+1, (1,j,k+1), (1,j+1,k+1)): the base is
# counter-clockwise seen from the top, as Gmsh, Abaqus and FEBio number it
_WEDGE_TETS = [(0, 1, 2, 5), (0, 1, 5, 4), (0, 4, 5, 3)]

# canonical numbering -> each format's: cells_in_format = cells[:, NODE_ORDER[fmt][type]]
NODE_ORDER = {
    "gmsh": {"hexahedron": list(range(8)), "wedge": list(range(6)), "tetra": list(range(4))},
    "abaqus": {"hexahedron": list(range(8)), "wedge": list(range(6)), "tetra": list(range(4))},
    "febio": {"hexahedron": list(range(8)), "wedge": list(range(6)), "tetra": list(range(4))},
    "vtk": {"hexahedron": list(range(8)), "wedge": [0, 2, 1, 3, 5, 4], "tetra": list(range(4))},
}


def in_format(cells: dict, fmt: str) -> dict:
    """Cells renumbered from the canonical order into format ``fmt``'s own."""
    return {t: np.asarray(c)[:, NODE_ORDER[fmt][t]] for t, c in cells.items()}


@dataclass
class VolumeMesh:
    points: np.ndarray
    cells: dict                        # cell type -> (n, k) int array (meshio names), canonical numbering
    cell_data: dict = field(default_factory=dict)   # name -> {cell type: array}
    point_data: dict = field(default_factory=dict)
    point_sets: dict = field(default_factory=dict)   # name -> int array of nodes
    groups: list = field(default_factory=list)
    solids: list = field(default_factory=list)
    bodies: list = field(default_factory=list)
    grids: list = field(default_factory=list)      # per body: cell boundaries along u, v, w (grid_cell's)

    def to_meshio(self, fmt: str = "vtk"):
        """A meshio mesh with cells numbered as format ``fmt`` wants them."""
        import meshio
        cells = in_format(self.cells, fmt)
        types = list(cells)
        return meshio.Mesh(self.points, [(t, cells[t]) for t in types],
                           point_data=self.point_data,
                           cell_data={k: [v[t] for t in types] for k, v in self.cell_data.items()},
                           point_sets=self.point_sets)

    def cell_volumes(self) -> dict:
        """Volume of every cell (the integral of det J of its shape functions)."""
        from ._elements import element_jacobians
        out = {}
        for t, c in self.cells.items():
            J, w = element_jacobians(self.points, c, t, "gmsh")
            out[t] = np.einsum("mq,q->m", np.linalg.det(J), w)
        return out


@dataclass
class MeshSummary:
    """What an export's mesh is: per body its resolution, volume error and worst element."""

    bodies: list                      # dicts: solid, resolution (cells meshed along u, v, w), start_resolution,
    #                                   cells, graded_lines, exact_volume_mm3, mesh_volume_mm3, volume_error,
    #                                   min_scaled_jacobian, worst_at_uvw, refined
    regions: dict                     # fibre group -> number of cells
    separate_bodies: bool             # True when solids were asked for by name (they may overlap)

    def as_dict(self) -> dict:
        return {"bodies": self.bodies, "regions": self.regions, "separate_bodies": self.separate_bodies}

    def lines(self) -> list[str]:
        out = []
        for b in self.bodies:
            how = ""
            if b["refined"]:
                how = f" (refined from {'x'.join(map(str, b['start_resolution']))}"
                if any(b["graded_lines"]):
                    how += (f"; graded: {', '.join(map(str, b['graded_lines']))} grid lines bisected in along u, v, "
                            "w where elements inverted")
                how += ")"
            out.append(f"body {b['solid']}: {b['cells']} cells at {'x'.join(map(str, b['resolution']))}"
                       f"{how}, volume {b['mesh_volume_mm3']:.1f} mm^3 "
                       f"({100 * b['volume_error']:+.2f} % of exact), min scaled Jacobian "
                       f"{b['min_scaled_jacobian']:.3f}")
        if self.regions:
            out.append("regions: " + ", ".join(f"{g} {n}" for g, n in self.regions.items()))
        return out


def _resolution(resolution, periodic=(False, False, False)) -> tuple[int, int, int]:
    res = tuple(int(r) for r in (resolution if isinstance(resolution, (list, tuple)) else (resolution,) * 3))
    if len(res) != 3 or min(res) < 1:
        raise ParameterError(f"resolution: got {resolution!r}; need three positive integers")
    for a, (r, p) in enumerate(zip(res, periodic, strict=True)):
        if p and r < 3:
            raise ParameterError(f"resolution: got {r} cells around the periodic direction {'uvw'[a]}; need at least 3")
    return res


def _grids(res, periodic, u_lines=()) -> list[np.ndarray]:
    """Node parameters along u, v, w: uniform, plus the extra u lines (nested solids' radii)."""
    grids = [np.arange(r if p else r + 1) / r for r, p in zip(res, periodic, strict=True)]
    if len(u_lines) and not periodic[0]:
        extra = [x for x in u_lines if 0 < x < 1 and np.min(np.abs(grids[0] - x)) > 0.25 / res[0]]
        grids[0] = np.unique(np.concatenate([grids[0], extra]))
    return grids


def volume_mesh(solid: BSplineSolid, resolution=DEFAULT_RESOLUTION, *, kind: str = "hex", solid_id: int = 0,
                group_id: int = 0, u_lines=(), grids=None) -> VolumeMesh:
    """The fibre-aligned volumetric mesh of one solid at one resolution (see the module notes).

    ``u_lines`` adds grid lines at those u (the radius of a nested solid around the axis, so that it gets
    cells of its own). ``grids`` (node parameters along u, v and w, increasing, from 0 to 1; a periodic
    direction without its 1) replaces the uniform grid of ``resolution``: what :func:`adequate_mesh` grades.
    """
    if kind not in ("hex", "tet"):
        raise ParameterError(f"kind: got {kind!r}; need 'hex' or 'tet'")
    per = solid.periodic
    if grids is None:
        grids = _grids(_resolution(resolution, per), per, u_lines)
    else:
        grids = [np.asarray(g, dtype=float) for g in grids]
        _resolution([len(g) - (0 if p else 1) for g, p in zip(grids, per, strict=True)], per)
        for a, (g, p) in enumerate(zip(grids, per, strict=True)):
            if g.ndim != 1 or g[0] != 0.0 or not np.all(np.diff(g) > 0) or g[-1] > 1.0 or (not p and g[-1] != 1.0):
                raise ParameterError(f"grids: the nodes along {'uvw'[a]} must increase from 0 to 1 (a periodic "
                                     "direction without its 1)")
    # cells per direction (the extra u lines included)
    ru, rv, rw = (len(g) - (0 if p else 1) for g, p in zip(grids, per, strict=True))
    counts = [len(g) for g in grids]
    node = np.arange(int(np.prod(counts))).reshape(counts)
    cyl = solid.topology == "cylinder"
    if cyl:
        node[0] = node[0, :1]
    uniq, inv = np.unique(node.ravel(), return_inverse=True)
    node = inv.reshape(counts)
    gi = np.unravel_index(uniq, counts)
    params = np.stack([grids[0][gi[0]], grids[1][gi[1]], grids[2][gi[2]]], -1)
    points = solid.evaluate(params)
    nv = counts[1]
    ii, jj, kk = np.meshgrid(np.arange(ru), np.arange(rv), np.arange(rw), indexing="ij")
    order = np.lexsort((ii.ravel(), jj.ravel(), kk.ravel()))   # k slowest, then j, then i
    ii, jj, kk = ii.ravel()[order], jj.ravel()[order], kk.ravel()[order]

    def n(di, dj, dk, sel):
        return node[ii[sel] + di, (jj[sel] + dj) % nv if per[1] else jj[sel] + dj, kk[sel] + dk]

    wedge = (ii == 0) & cyl
    hexes = ~wedge
    hex_cells = np.stack([n(*o, hexes) for o in _HEX], -1)
    wedge_cells = np.stack([n(0, 0, 0, wedge), n(1, 0, 0, wedge), n(1, 1, 0, wedge),
                            n(0, 0, 1, wedge), n(1, 0, 1, wedge), n(1, 1, 1, wedge)], -1)
    ends = [np.append(g, 1.0) if p else g for g, p in zip(grids, per, strict=True)]
    centre = np.stack([(ends[0][ii] + ends[0][ii + 1]) / 2, (ends[1][jj] + ends[1][jj + 1]) / 2,
                       (ends[2][kk] + ends[2][kk + 1]) / 2], -1)
    J = solid.jacobian(centre)
    fib = J[:, :, 2] / np.linalg.norm(J[:, :, 2], axis=1, keepdims=True)
    cross = J[:, :, 0] - np.einsum("nd,nd->n", J[:, :, 0], fib)[:, None] * fib
    cross /= np.linalg.norm(cross, axis=1, keepdims=True)
    if solid.signed_volume() < 0:  # left-handed: mirror the node order so every cell has positive volume
        hex_cells = hex_cells[:, [0, 3, 2, 1, 4, 7, 6, 5]]
        wedge_cells = wedge_cells[:, [0, 2, 1, 3, 5, 4]]
    cells, data_f, data_c = {}, {}, {}
    if kind == "hex":
        if hexes.any():
            cells["hexahedron"] = hex_cells
            data_f["hexahedron"], data_c["hexahedron"] = fib[hexes], cross[hexes]
        if wedge.any():
            cells["wedge"] = wedge_cells
            data_f["wedge"], data_c["wedge"] = fib[wedge], cross[wedge]
        cell_index = {"hexahedron": np.flatnonzero(hexes), "wedge": np.flatnonzero(wedge)}
    else:
        tets, owner = [], []
        for t in _HEX_TETS:
            tets.append(hex_cells[:, t])
            owner.append(np.flatnonzero(hexes))
        for t in _WEDGE_TETS:
            tets.append(wedge_cells[:, t])
            owner.append(np.flatnonzero(wedge))
        tet = np.concatenate(tets)
        own = np.concatenate(owner)
        o = np.argsort(own, kind="stable")
        tet, own = tet[o], own[o]
        cells["tetra"] = tet
        data_f["tetra"], data_c["tetra"] = fib[own], cross[own]
        cell_index = {"tetra": own}
    cells = {t: c for t, c in cells.items() if len(c)}
    pj = solid.jacobian(params)[:, :, 2]
    pfib = pj / np.linalg.norm(pj, axis=1, keepdims=True)
    bad = ~np.all(np.isfinite(pfib), axis=1)
    if np.any(bad):  # nodes where dV/dw vanishes: none on a valid solid, but never write NaN
        pfib[bad] = 0.0
    return VolumeMesh(points, cells,
                      cell_data={"fiber": data_f, "cross_fiber": data_c,
                                 "fibre_group": {t: np.full(len(c), group_id, dtype=np.int32)
                                                 for t, c in cells.items()},
                                 "solid_id": {t: np.full(len(c), solid_id, dtype=np.int32) for t, c in cells.items()},
                                 "body": {t: np.zeros(len(c), dtype=np.int32) for t, c in cells.items()},
                                 "grid_cell": {t: cell_index[t].astype(np.int32) for t in cells}},
                      point_data={"uvw": params, "fiber": pfib},
                      point_sets={"origin": np.flatnonzero(params[:, 2] == 0.0),
                                  "insertion": np.flatnonzero(params[:, 2] == 1.0)},
                      bodies=[], grids=[ends])


def _cell_count(res, kind: str) -> int:
    n = res[0] * res[1] * res[2]
    return 6 * n if kind == "tet" else n


def grid_index(mesh: VolumeMesh, index, body: int = 0):
    """(i, j, k) of ``grid_cell`` values of a body."""
    ends = mesh.grids[body]
    ru, rv = len(ends[0]) - 1, len(ends[1]) - 1
    index = np.asarray(index)
    return index % ru, (index // ru) % rv, index // (ru * rv)


def cell_centres(mesh: VolumeMesh, index, body: int = 0) -> np.ndarray:
    """Parametric centres of grid cells of a body (what regions are decided at)."""
    i, j, k = grid_index(mesh, index, body)
    e = mesh.grids[body]
    return np.stack([(e[0][i] + e[0][i + 1]) / 2, (e[1][j] + e[1][j + 1]) / 2, (e[2][k] + e[2][k + 1]) / 2], -1)


def _bisected(grid: np.ndarray, intervals, periodic: bool) -> np.ndarray:
    """``grid`` with a node added at the middle of each of its ``intervals`` (indices of cells along it)."""
    ends = np.append(grid, 1.0) if periodic else grid
    i = np.unique(np.asarray(intervals, dtype=np.int64))
    return np.unique(np.concatenate([grid, (ends[i] + ends[i + 1]) / 2]))


def _graded(base, extra, periodic, u_lines) -> list[np.ndarray]:
    """The uniform grid of ``base`` cells with the septum radii and the ``extra`` (bisection) nodes added."""
    grids = _grids(base, periodic, u_lines)
    return [np.unique(np.concatenate([g, np.asarray(sorted(x), dtype=float)])) for g, x in
            zip(grids, extra, strict=True)]


def adequate_mesh(solid: BSplineSolid, resolution=DEFAULT_RESOLUTION, *, kind: str = "hex",
                  tol: float = VOLUME_TOLERANCE, max_cells: int = MAX_CELLS, name: str = "solid", u_lines=()):
    """The mesh of a solid from ``resolution``, refined until every element is positive (at its corners and
    integration points) and its volume is within ``tol`` of the exact one.

    Two kinds of step, each trying u, v and w and keeping the best:

    - while an element is not positive, the grid is graded where it is: the intervals (along one direction)
      of the cells holding such elements are bisected. Keeps the direction that mends the most of them per
      cell added (where none mends any: the fewest left), then the smallest volume error.
    - while the volume is off, the uniform part of the grid gets 1.5 times the cells along one direction
      (the bisection nodes stay). Keeps the smallest volume error, then the fewest non-positive elements.

    Returns ``(mesh, info)``; ``info["graded_lines"]`` counts the nodes bisection added per direction.

    Raises
    ------
    MyosolidError
        ``EXPORT_ELEMENT_INVERTED`` (naming the first bad element) or ``EXPORT_VOLUME_UNRESOLVED`` when
        ``max_cells`` is reached first.
    """
    per = solid.periodic
    base: list[int] = list(_resolution(resolution, per))
    extra: list[set] = [set(), set(), set()]
    exact = solid.volume()

    def cells_of(grids) -> int:
        n = [len(g) - (0 if p else 1) for g, p in zip(grids, per, strict=True)]
        return _cell_count(n, kind)

    def measure(grids):
        m = volume_mesh(solid, kind=kind, grids=grids)
        q = element_quality(m.points, m.cells, "gmsh")
        return m, q, q.volume / exact - 1.0

    grids = _graded(base, extra, per, u_lines)
    mesh, q, err = measure(grids)
    start = tuple(base)
    while not (q.positive and abs(err) <= tol):
        best = None
        if not q.positive:
            bad = [mesh.cell_data["grid_cell"][t][i] for t, i in q.nonpositive.items()]
            ijk = grid_index(mesh, np.concatenate(bad))
        for a in range(3):
            b, x = list(base), [set(e) for e in extra]
            if not q.positive:
                g = _bisected(grids[a], ijk[a], per[a])
                x[a] |= set(np.setdiff1d(g, grids[a]).tolist())
            else:
                b[a] = max(b[a] + 1, math.ceil(1.5 * b[a]))
            cand_grids = _graded(b, x, per, u_lines)
            if cells_of(cand_grids) > max_cells or cells_of(cand_grids) == cells_of(grids):
                continue
            cand = measure(cand_grids)
            n_bad, off, added = cand[1].n_nonpositive, abs(cand[2]), cells_of(cand_grids) - cells_of(grids)
            key: tuple[float, ...]
            if not q.positive:   # most inverted elements mended per cell added (none mended: fewest left)
                key = (-(q.n_nonpositive - n_bad) / added, n_bad, off) if n_bad < q.n_nonpositive else \
                    (math.inf, n_bad, off)
            else:
                key = (off, n_bad)
            key += (cells_of(cand_grids),)
            if best is None or key < best[0]:
                best = (key, b, x, cand_grids, cand)
        if best is None:
            at = tuple(len(g) - (0 if p else 1) for g, p in zip(grids, per, strict=True))
            if not q.positive:
                t, i = q.first_nonpositive
                g = mesh.cell_data["grid_cell"][t][i]
                ijk = tuple(int(x) for x in grid_index(mesh, int(g)))
                why = ("the six-way split of a strongly sheared cell inverts before the cell itself does, so the "
                       "hexahedral mesh (--kind hex) may be positive; if it is not either, the solid may fold there "
                       "(run `myosolid validate`)" if kind == "tet" else
                       "the solid may fold there (run `myosolid validate`)")
                raise MyosolidError(
                    f"solid {name!r}: {q.n_nonpositive} elements stay inverted at {max_cells} cells; the first is "
                    f"{t} {i} (grid cell i, j, k = {ijk} at resolution {at}); {why}", code="EXPORT_ELEMENT_INVERTED")
            raise MyosolidError(f"solid {name!r}: the mesh volume stays {100 * err:+.2f} % off the exact volume at "
                                f"{max_cells} cells (need within {100 * tol:.2f} %)", code="EXPORT_VOLUME_UNRESOLVED")
        _, base, extra, grids, (mesh, q, err) = best
    meshed = [len(g) - (0 if p else 1) for g, p in zip(grids, per, strict=True)]
    info = {"solid": name, "resolution": meshed, "cells": int(sum(len(c) for c in mesh.cells.values())),
            "u_lines": [float(x) for x in sorted(set(np.round(_grids(base, per, u_lines)[0], 12))
                                                - set(np.round(np.arange(base[0] + 1) / base[0], 12)))],
            "graded_lines": [len(set(np.round(g, 12)) - set(np.round(u, 12)))
                             for g, u in zip(grids, _grids(base, per, u_lines), strict=True)],
            "exact_volume_mm3": float(exact), "mesh_volume_mm3": float(q.volume), "volume_error": float(err),
            "min_scaled_jacobian": float(q.min_scaled_jacobian),
            "worst_at_uvw": [round(float(x), 4) for x in
                             cell_centres(mesh, [int(mesh.cell_data["grid_cell"][q.worst[0]][q.worst[1]])])[0]]
            if q.worst else None,
            "start_resolution": list(start),
            "refined": tuple(base) != start or any(any(x) for x in extra)}
    return mesh, info


def roots(muscle) -> list[str]:
    """Solids nested in no other, in document order: what an export makes its bodies by default."""
    children = {link.child for link in muscle.nesting}
    return [i for i in muscle.solids if i not in children]


def _descendants(muscle, root: str) -> list[tuple[int, str]]:
    """Solids nested (directly or not) in ``root``, with their depth below it."""
    kids: dict = {}
    for link in muscle.nesting:
        kids.setdefault(link.parent, []).append(link.child)
    out, frontier, depth = [], [root], 0
    while frontier:
        depth += 1
        frontier = [c for p in frontier for c in kids.get(p, [])]
        out += [(depth, c) for c in frontier]
    return out


def _nested_radii(muscle, body_id: str) -> list[float]:
    """u of the outer surface of solids nested around the body's axis (a septum): a grid line goes there."""
    if muscle.solids[body_id].solid.topology != "cylinder":
        return []
    out = []
    for link in muscle.nesting:
        child = muscle.solids[link.child]
        if link.parent == body_id and child.solid.topology == "cylinder" and child.fibre_group:
            out.append(float(np.max(np.asarray(link.parameters)[..., 0])))
    return out


def _assign_regions(muscle, mesh: VolumeMesh, body_solid: BSplineSolid, body_id: str, groups: list,
                    solids: list) -> None:
    """Group, fibre direction and region solid of each cell from the compartment holding its centre."""
    from ._fibres import fibre_field, fibre_solid_order

    # the library's one fibre field (deepest first, then big ones first: each claims its points, so fewer are
    # tried on the next); two starts and 30 damped Newton steps decide inside or outside
    nested = [c for d, c in _descendants(muscle, body_id) if muscle.solids[c].fibre_group]
    if not nested:
        return
    comps = fibre_solid_order(muscle, nested)
    # a body with fibres of its own keeps them outside its compartments; one without (measured fibres in
    # fibre-aligned solids that cover the tracts' region, spec #fibre-aligned) takes the nearest one's everywhere
    reach = 0.0 if muscle.solids[body_id].fibre_group else math.inf
    if reach:
        ff = fibre_field(muscle, mesh.points, solids=comps, reach_mm=reach, candidates=2, max_iter=30)
        mesh.point_data["fiber"][ff.defined] = ff.direction[ff.defined]
    for t in mesh.cells:
        uvw = cell_centres(mesh, mesh.cell_data["grid_cell"][t])
        uniq, back = np.unique(uvw, axis=0, return_inverse=True)
        back = back.ravel()
        x = body_solid.evaluate(uniq)
        ff = fibre_field(muscle, x, solids=comps, reach_mm=reach, candidates=2, max_iter=30)
        owner = np.full(len(uniq), -1)
        for k, cid in enumerate(ff.solids):
            rows = ff.solid == k
            if not rows.any():
                continue
            if cid not in solids:
                solids.append(cid)
            owner[rows] = solids.index(cid)
        fib, cross = ff.direction, ff.cross
        have = owner[back] >= 0
        sel = np.flatnonzero(have)
        grp = mesh.cell_data["fibre_group"][t]
        sid = mesh.cell_data["solid_id"][t]
        for s in np.unique(owner[back][sel]):
            rows = sel[owner[back][sel] == s]
            gname = muscle.solids[solids[s]].fibre_group
            if gname not in groups:
                groups.append(gname)
            grp[rows] = groups.index(gname)
            sid[rows] = s
        mesh.cell_data["fiber"][t][sel] = fib[back][sel]
        mesh.cell_data["cross_fiber"][t][sel] = cross[back][sel]


def check_volume_tolerance(tol) -> float:
    """``tol`` as a float, or ``ParameterError`` unless it is a real number in (0, MAX_VOLUME_TOLERANCE]."""
    if isinstance(tol, bool) or not isinstance(tol, numbers.Real) or not 0 < float(tol) <= MAX_VOLUME_TOLERANCE:
        raise ParameterError(f"volume tolerance: got {tol!r}; need a fraction in (0, {MAX_VOLUME_TOLERANCE}] "
                             f"(default {VOLUME_TOLERANCE}: the mesh volume within 0.5 % of the solid's)")
    return float(tol)


def muscle_mesh(muscle, resolution=DEFAULT_RESOLUTION, *, kind: str = "hex", solids=None,
                tol: float = VOLUME_TOLERANCE, max_cells: int = MAX_CELLS):
    """The volumetric mesh an export writes: one body per root solid with compartments as regions, or the
    named ``solids`` as separate bodies (see the module notes). Returns ``(VolumeMesh, MeshSummary)``."""
    tol = check_volume_tolerance(tol)
    separate = solids is not None
    ids = list(solids) if separate else roots(muscle)
    for i in ids:
        if i not in muscle.solids:
            raise ParameterError(f"solids: no solid {i!r}; the document has {', '.join(muscle.solids)}")
    if not ids:
        raise ParameterError("solids: need at least one solid id")
    groups: list = []
    region_solids: list = list(ids)
    parts, infos = [], []
    offset = 0
    # linked parts (format 1.1 links: a branched muscle's trunk and branches) are one body; their joined caps
    # are neither origin nor insertion, and each link keeps its two caps' nodes (``link<i>_a``, ``link<i>_b``)
    def cap_join(k) -> bool:   # a link between two caps (what a branched reconstruction writes)
        wa, wb = np.asarray(k.a_parameters)[:, 2], np.asarray(k.b_parameters)[:, 2]
        return bool(np.all(wa == wa[0]) and np.all(wb == wb[0]) and wa[0] in (0.0, 1.0) and wb[0] in (0.0, 1.0))

    links = [k for k in getattr(muscle, "links", []) if k.a in ids and k.b in ids and cap_join(k)] \
        if not separate else []
    joined: dict[str, list[float]] = {}
    owner = {sid: sid for sid in ids}

    def root(x):
        while owner[x] != x:
            x = owner[x]
        return x

    for k in links:
        joined.setdefault(k.a, []).append(float(k.a_parameters[0, 2]))
        joined.setdefault(k.b, []).append(float(k.b_parameters[0, 2]))
        ra, rb = sorted((root(k.a), root(k.b)), key=ids.index)   # a body is named by its first solid
        owner[rb] = ra
    body_of = {sid: ids.index(root(sid)) for sid in ids}
    for b, sid in enumerate(ids):
        rec = muscle.solids[sid]
        g = rec.fibre_group or "whole"
        if g not in groups:
            groups.append(g)
        lines = () if separate else _nested_radii(muscle, sid)
        m, info = adequate_mesh(rec.solid, resolution, kind=kind, tol=tol, max_cells=max_cells, name=sid,
                                u_lines=lines)
        for t in m.cells:
            m.cell_data["fibre_group"][t][:] = groups.index(g)
            m.cell_data["solid_id"][t][:] = b
            m.cell_data["body"][t][:] = body_of[sid]
        if not separate:
            _assign_regions(muscle, m, rec.solid, sid, groups, region_solids)
        parts.append((m, offset))
        infos.append(info)
        offset += len(m.points)
    points = np.concatenate([m.points for m, _ in parts])
    types = sorted({t for m, _ in parts for t in m.cells}, key=["hexahedron", "wedge", "tetra"].index)
    cells = {t: np.concatenate([m.cells[t] + off for m, off in parts if t in m.cells]) for t in types}
    cell_data = {}
    for name in parts[0][0].cell_data:
        cell_data[name] = {t: np.concatenate([m.cell_data[name][t] for m, _ in parts if t in m.cells]) for t in types}
    point_data = {k: np.concatenate([m.point_data[k] for m, _ in parts]) for k in parts[0][0].point_data}
    sets = {}
    for name, cap in (("origin", 0.0), ("insertion", 1.0)):
        free = [(m, off, i) for (m, off), i in zip(parts, ids, strict=True) if cap not in joined.get(i, [])]
        sets[name] = np.concatenate([m.point_sets[name] + off for m, off, _ in free] or [np.zeros(0, np.int64)])
        if len(ids) > 1:
            for m, off, i in free:
                sets[f"{i}_{name}"] = m.point_sets[name] + off
    for n, k in enumerate(links, start=1):
        for side, sid, w in (("a", k.a, float(k.a_parameters[0, 2])), ("b", k.b, float(k.b_parameters[0, 2]))):
            m, off = parts[ids.index(sid)]
            sets[f"link{n}_{side}"] = m.point_sets["origin" if w == 0.0 else "insertion"] + off
    for name in ("fiber", "cross_fiber"):   # 0/0 where dV/dw (or dV/du off the fibre) vanishes: never written
        for t in types:
            bad = np.flatnonzero(~np.all(np.isfinite(cell_data[name][t]), axis=1))
            if bad.size:
                c = int(bad[0])
                raise MyosolidError(
                    f"{name} of {bad.size} {t} cells is undefined (first: cell {c}, grid cell "
                    f"{int(cell_data['grid_cell'][t][c])} of body {ids[int(cell_data['body'][t][c])]!r}, region "
                    f"{region_solids[int(cell_data['solid_id'][t][c])]!r}): dV/dw vanishes there, so the solid "
                    "is degenerate; validate the document (det J) and fix the lattice", code="EXPORT_AXES")
    vm = VolumeMesh(points, cells, cell_data, point_data, sets, groups, region_solids, list(ids),
                    [m.grids[0] for m, _ in parts])
    regions = {}
    for gi, gname in enumerate(groups):
        regions[gname] = int(sum(int(np.sum(cell_data["fibre_group"][t] == gi)) for t in types))
    return vm, MeshSummary(infos, regions, separate)
