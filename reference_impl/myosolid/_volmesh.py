"""Volumetric meshes from the (u, v, w) grid: hexahedra along the fibres, wedges at the axis, tetrahedra.

The grid of a solid at resolution (r_u, r_v, r_w) is a structured mesh aligned
with the fibres: cell (i, j, k) spans [u_i, u_i+1] x [v_j, v_j+1] x [w_k, w_k+1].
On a cylinder the cells touching the axis are wedges (their axis edge is one
node per w). The tetrahedral version splits every hexahedron into six and every
wedge into three, with positive volume. Cell data: ``fiber`` (unit dV/dw at the
cell's parametric centre), ``cross_fiber`` (unit, the part of dV/du orthogonal to
the fibre), ``fibre_group`` and ``solid_id`` (integers, names in ``groups`` and
``solids``); point data: ``uvw`` and ``fiber``. Node sets ``origin`` (w = 0) and
``insertion`` (w = 1). Cells are ordered solid by solid, then k, j, i (w slowest),
the same in every format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._errors import ParameterError
from ._solid import BSplineSolid

__all__ = ["VolumeMesh", "volume_mesh", "muscle_volume_mesh"]

# Hexahedron (VTK / Gmsh / Abaqus order): bottom quad at w_k counter-clockwise seen from +w, then top.
_HEX = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
# six tetrahedra of a hexahedron around its diagonal 0-6, each positively oriented
_HEX_TETS = [(0, 1, 2, 6), (0, 2, 3, 6), (0, 3, 7, 6), (0, 7, 4, 6), (0, 4, 5, 6), (0, 5, 1, 6)]
# a wedge at the axis: nodes (axis k, (1,j,k), (1,j+1,k), axis k+1, (1,j,k+1), (1,j+1,k+1))
_WEDGE_TETS = [(0, 1, 2, 5), (0, 1, 5, 4), (0, 4, 5, 3)]


@dataclass
class VolumeMesh:
    points: np.ndarray
    cells: dict                        # cell type -> (n, k) int array (meshio names)
    cell_data: dict = field(default_factory=dict)   # name -> {cell type: array}
    point_data: dict = field(default_factory=dict)
    point_sets: dict = field(default_factory=dict)   # name -> int array of nodes
    groups: list = field(default_factory=list)
    solids: list = field(default_factory=list)

    def to_meshio(self):
        import meshio
        types = list(self.cells)
        return meshio.Mesh(self.points, [(t, self.cells[t]) for t in types],
                           point_data=self.point_data,
                           cell_data={k: [v[t] for t in types] for k, v in self.cell_data.items()},
                           point_sets=self.point_sets)

    def cell_volumes(self) -> dict:
        """Volume of every cell (tetra exactly; hexahedra and wedges by their tetrahedra)."""
        out = {}
        for t, c in self.cells.items():
            split = {"tetra": [(0, 1, 2, 3)], "hexahedron": _HEX_TETS, "wedge": _WEDGE_TETS}[t]
            if t == "wedge":
                c = c[:, [0, 2, 1, 3, 5, 4]]  # back from the VTK winding to the one of _WEDGE_TETS
            vol = 0.0
            for a, b, cc, d in split:
                p = self.points
                vol = vol + np.einsum("ij,ij->i", np.cross(p[c[:, b]] - p[c[:, a]], p[c[:, cc]] - p[c[:, a]]),
                                      p[c[:, d]] - p[c[:, a]]) / 6.0
            out[t] = vol
        return out


def volume_mesh(solid: BSplineSolid, resolution=(4, 24, 16), *, kind: str = "hex", solid_id: int = 0,
                group_id: int = 0) -> VolumeMesh:
    """The fibre-aligned volumetric mesh of one solid (see the module notes)."""
    if kind not in ("hex", "tet"):
        raise ParameterError(f"kind: got {kind!r}; need 'hex' or 'tet'")
    res = tuple(int(r) for r in (resolution if isinstance(resolution, (list, tuple)) else (resolution,) * 3))
    if len(res) != 3 or min(res) < 1:
        raise ParameterError(f"resolution: got {resolution!r}; need three positive integers")
    per = solid.periodic
    counts = [r if p else r + 1 for r, p in zip(res, per)]
    grids = [np.arange(c) / r for c, r in zip(counts, res)]
    node = np.arange(int(np.prod(counts))).reshape(counts)
    cyl = solid.topology == "cylinder"
    if cyl:
        node[0] = node[0, :1]
    uniq, inv = np.unique(node.ravel(), return_inverse=True)
    node = inv.reshape(counts)
    gi = np.unravel_index(uniq, counts)
    params = np.stack([grids[0][gi[0]], grids[1][gi[1]], grids[2][gi[2]]], -1)
    points = solid.evaluate(params)
    ru, rv, rw = res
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
    centre = np.stack([(ii + 0.5) / ru, (jj + 0.5) / rv, (kk + 0.5) / rw], -1)
    J = solid.jacobian(centre)
    fib = J[:, :, 2] / np.linalg.norm(J[:, :, 2], axis=1, keepdims=True)
    cross = J[:, :, 0] - np.einsum("nd,nd->n", J[:, :, 0], fib)[:, None] * fib
    cross /= np.linalg.norm(cross, axis=1, keepdims=True)
    sign = 1.0 if solid.signed_volume() > 0 else -1.0
    if sign < 0:  # left-handed: mirror the node order so every cell has positive volume
        hex_cells = hex_cells[:, [0, 3, 2, 1, 4, 7, 6, 5]]
        wedge_cells = wedge_cells[:, [0, 2, 1, 3, 5, 4]]
    cells, data_f, data_c = {}, {}, {}
    if kind == "hex":
        if hexes.any():
            cells["hexahedron"] = hex_cells
            data_f["hexahedron"], data_c["hexahedron"] = fib[hexes], cross[hexes]
        if wedge.any():
            # meshio (VTK) wedge: the base triangle is wound the other way round from its top
            cells["wedge"] = wedge_cells[:, [0, 2, 1, 3, 5, 4]]
            data_f["wedge"], data_c["wedge"] = fib[wedge], cross[wedge]
        # keep one cell order: hexahedra and wedges are interleaved by k; record the global index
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
    mesh = VolumeMesh(points, cells,
                      cell_data={"fiber": data_f, "cross_fiber": data_c,
                                 "fibre_group": {t: np.full(len(c), group_id, dtype=np.int32) for t, c in cells.items()},
                                 "solid_id": {t: np.full(len(c), solid_id, dtype=np.int32) for t, c in cells.items()},
                                 "grid_cell": {t: cell_index[t].astype(np.int32) for t in cells}},
                      point_data={"uvw": params, "fiber": pfib},
                      point_sets={"origin": np.flatnonzero(params[:, 2] == 0.0),
                                  "insertion": np.flatnonzero(params[:, 2] == 1.0)})
    return mesh


def muscle_volume_mesh(muscle, resolution=(4, 24, 16), *, kind: str = "hex", solids=None) -> VolumeMesh:
    """One mesh with every (or the named) solids of a muscle, fibre groups as integer parts."""
    ids = list(solids) if solids is not None else list(muscle.solids)
    groups = sorted({muscle.solids[i].fibre_group or "whole" for i in ids})
    parts = []
    offset = 0
    for sid, i in enumerate(ids):
        rec = muscle.solids[i]
        m = volume_mesh(rec.solid, resolution, kind=kind, solid_id=sid, group_id=groups.index(rec.fibre_group or "whole"))
        parts.append((m, offset))
        offset += len(m.points)
    points = np.concatenate([m.points for m, _ in parts])
    types = sorted({t for m, _ in parts for t in m.cells}, key=["hexahedron", "wedge", "tetra"].index)
    cells = {t: np.concatenate([m.cells[t] + off for m, off in parts if t in m.cells]) for t in types}
    cell_data = {}
    for name in parts[0][0].cell_data:
        cell_data[name] = {t: np.concatenate([m.cell_data[name][t] for m, _ in parts if t in m.cells]) for t in types}
    point_data = {k: np.concatenate([m.point_data[k] for m, _ in parts]) for k in parts[0][0].point_data}
    sets = {}
    for name in ("origin", "insertion"):
        sets[name] = np.concatenate([m.point_sets[name] + off for m, off in parts])
        for (m, off), i in zip(parts, ids):
            sets[f"{i}_{name}"] = m.point_sets[name] + off
    return VolumeMesh(points, cells, cell_data, point_data, sets, groups, ids)
