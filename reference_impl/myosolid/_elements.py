"""Finite elements as each export format numbers them: reference nodes, signed Jacobians, volume, quality.

Every format numbers the corners of a hexahedron the same way (bottom face
counter-clockwise seen from the top, then the top face above it), and the
corners of a tetrahedron with (0, 1, 2) counter-clockwise seen from node 3.
Wedges (prisms) differ:

- **Gmsh** (prism, type 6), **Abaqus / CalculiX** (``C3D6``) and **FEBio**
  (``penta6``): reference nodes (r, s, t) = (0,0,-1) (1,0,-1) (0,1,-1) (0,0,1)
  (1,0,1) (0,1,1), so the base triangle 0-1-2 is counter-clockwise seen from
  the top 3-4-5.
- **VTK** (``VTK_WEDGE``, also meshio's ``wedge``): the base 0-1-2, by the right
  hand rule, has its normal pointing away from the top 3-4-5, so the base is
  clockwise seen from the top.

An element is positive when det J > 0 at every corner and every integration
point of its format's rule (2x2x2 Gauss for hexahedra; 3-point triangle x
2-point Gauss for wedges; one point for linear tetrahedra). This module knows
the formats only from those published conventions; the writers'
node orders live in ``_volmesh`` and are checked against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FORMATS", "reference_nodes", "element_jacobians", "ElementQuality", "element_quality"]

FORMATS = ("vtk", "gmsh", "abaqus", "febio")

_HEX_NODES = np.array([(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1),
                       (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)], dtype=float)
_PRISM_NODES = np.array([(0, 0, -1), (1, 0, -1), (0, 1, -1), (0, 0, 1), (1, 0, 1), (0, 1, 1)], dtype=float)
# VTK: base 0-1-2 has its outward normal pointing away from 3-4-5 (vtkCellType documentation)
_VTK_PRISM_NODES = np.array([(0, 0, -1), (0, 1, -1), (1, 0, -1), (0, 0, 1), (0, 1, 1), (1, 0, 1)], dtype=float)
_TET_NODES = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], dtype=float)

_G = 1.0 / np.sqrt(3.0)
_RULES = {
    "hexahedron": (np.array([(a, b, c) for c in (-_G, _G) for b in (-_G, _G) for a in (-_G, _G)]), np.ones(8)),
    "wedge": (np.array([(r, s, t) for t in (-_G, _G) for r, s in ((1 / 6, 1 / 6), (2 / 3, 1 / 6), (1 / 6, 2 / 3))]),
              np.full(6, 1 / 6)),
    "tetra": (np.array([(0.25, 0.25, 0.25)]), np.array([1 / 6])),
}


def reference_nodes(fmt: str, cell_type: str) -> np.ndarray:
    """Natural coordinates of the nodes of a cell type (meshio name) as the format numbers them."""
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r}: need one of {FORMATS}")
    if cell_type == "hexahedron":
        return _HEX_NODES
    if cell_type == "wedge":
        return _VTK_PRISM_NODES if fmt == "vtk" else _PRISM_NODES
    if cell_type == "tetra":
        return _TET_NODES
    raise ValueError(f"cell type {cell_type!r}: need hexahedron, wedge or tetra")


def _shape_gradients(cell_type: str, nodes: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """dN_a/dxi at points xi (q, 3) for the element whose nodes sit at ``nodes``: (q, n_nodes, 3)."""
    q = len(xi)
    if cell_type == "hexahedron":
        a = nodes[None]                               # (1, 8, 3)
        f = 1.0 + a * xi[:, None, :]                  # (q, 8, 3)
        g = np.empty((q, len(nodes), 3))
        g[..., 0] = a[..., 0] * f[..., 1] * f[..., 2]
        g[..., 1] = f[..., 0] * a[..., 1] * f[..., 2]
        g[..., 2] = f[..., 0] * f[..., 1] * a[..., 2]
        return g / 8.0
    if cell_type == "wedge":
        r, s, t = xi[:, 0:1], xi[:, 1:2], xi[:, 2:3]
        nr, ns, nt = nodes[:, 0][None], nodes[:, 1][None], nodes[:, 2][None]
        # triangle factor: 1 - r - s at (0, 0), r at (1, 0), s at (0, 1)
        tri = np.where(nr == 1, r, np.where(ns == 1, s, 1.0 - r - s))
        dtr = np.where(nr == 1, 1.0, np.where(ns == 1, 0.0, -1.0)) * np.ones_like(r)
        dts = np.where(nr == 1, 0.0, np.where(ns == 1, 1.0, -1.0)) * np.ones_like(r)
        lin = 0.5 * (1.0 + nt * t)
        return np.stack([dtr * lin, dts * lin, tri * 0.5 * nt * np.ones_like(t)], -1)
    if cell_type == "tetra":
        bary_grad = np.array([[-1, -1, -1], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
        # node a sits at the reference corner nodes[a]; its shape function is that corner's barycentric
        corner = [int(np.flatnonzero((n == _TET_NODES).all(1))[0]) for n in nodes]
        return np.broadcast_to(bary_grad[corner][None], (q, len(nodes), 3)).copy()
    raise ValueError(f"cell type {cell_type!r}")


def element_jacobians(points: np.ndarray, cells: np.ndarray, cell_type: str, fmt: str, *, where: str = "gauss"):
    """Jacobian matrices dx/dxi of every cell at its integration points (``where="gauss"``) or corners.

    Returns (J, weights): J of shape (n_cells, q, 3, 3) (columns d/dxi_k), weights (q,) of the rule
    (None at corners). Nodes are read in the format's own numbering.
    """
    nodes = reference_nodes(fmt, cell_type)
    if where == "gauss":
        xi, wts = _RULES[cell_type]
    elif where == "corners":
        xi, wts = nodes, None
    else:
        raise ValueError("where: 'gauss' or 'corners'")
    dN = _shape_gradients(cell_type, nodes, xi)                   # (q, n, 3)
    X = np.asarray(points, dtype=float)[np.asarray(cells)]      # (m, n, 3)
    J = np.einsum("mnd,qnk->mqdk", X, dN)
    return J, wts


@dataclass
class ElementQuality:
    """Signed Jacobians of a mesh read in one format's convention."""

    n_cells: int
    n_nonpositive: int
    first_nonpositive: tuple | None     # (cell type, index within that type)
    min_det: float
    min_scaled_jacobian: float          # det J / (|J_1| |J_2| |J_3|), minimum over corners and integration points
    volume: float                       # sum of w det J over the integration points
    nonpositive: dict = field(default_factory=dict)   # cell type -> indices of the cells with a non-positive det J
    worst: tuple | None = None          # (cell type, index) of the cell with the smallest scaled Jacobian

    @property
    def positive(self) -> bool:
        return self.n_nonpositive == 0


def element_quality(points: np.ndarray, cells: dict, fmt: str) -> ElementQuality:
    """Quality of every cell (``{meshio cell type: (n, k) nodes}``) in the numbering of format ``fmt``."""
    n = bad = 0
    first = None
    min_det = min_sj = np.inf
    vol = 0.0
    which = {}
    worst_cell = None
    for t, c in cells.items():
        c = np.asarray(c)
        if not len(c):
            continue
        Jg, wts = element_jacobians(points, c, t, fmt, where="gauss")
        Jc, _ = element_jacobians(points, c, t, fmt, where="corners")
        J = np.concatenate([Jg, Jc], axis=1)
        det = np.linalg.det(J)
        scale = np.prod(np.linalg.norm(J, axis=2), axis=-1)
        sj = det / np.where(scale > 0, scale, np.inf)
        worst = det.min(axis=1)
        b = np.flatnonzero(~(worst > 0))
        if b.size and first is None:
            first = (t, int(b[0]))
        bad += int(b.size)
        which[t] = b
        n += len(c)
        min_det = min(min_det, float(worst.min()))
        per_cell = sj.min(axis=1)
        if float(per_cell.min()) < min_sj:
            min_sj = float(per_cell.min())
            worst_cell = (t, int(np.argmin(per_cell)))
        vol += float(np.einsum("mq,q->", np.linalg.det(Jg), wts))
    return ElementQuality(n, bad, first, float(min_det), float(min_sj), vol, which, worst_cell)
