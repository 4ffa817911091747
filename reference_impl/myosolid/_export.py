"""Exports for simulators and tools: boundary meshes, FE meshes with fibres, FEBio, EXR, USD TetMesh.

What is exported. By default the muscle is its root solid(s) (those nested in
no other): a volumetric export is one conforming mesh of the whole muscle
whose elements carry the fibre group and direction of the compartment that
holds them (:func:`._volmesh.muscle_mesh`); a boundary export is the whole
muscle's surface. ``solids=[...]`` (``--solids`` on the command line) exports
the named solids as separate bodies instead, and the file says so.

Elements. Every cell is written in the node numbering of the target format
(:mod:`._elements`), refined until it is positive at its corners and
integration points and the mesh volume is within 0.5 % of the exact volume,
and read back from the written file through that format's convention before
the file takes its name; the summary gives the volume error and the minimum
scaled Jacobian.

Units and frames. Meshes, FE files and EXR stay in the document's millimetres
and frame; GLB is in metres with +Y up (glTF 2.0), turned from the document's
declared anatomical frame; OpenSim and MuJoCo (:mod:`._simulators`) are in
metres.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import cast

import numpy as np

from ._atomic import atomic_write_bytes, atomic_write_text, replacing
from ._document import Muscle
from ._elements import element_quality
from ._errors import MyosolidError, ParameterError
from ._frames import frame_direction
from ._names import identifier, prim_name
from ._outputs import EXPORT_FORMATS, SUFFIXES, ExportResult, check_suffix, format_of
from ._simulators import export_mujoco, export_opensim
from ._usd import export_usd, register
from ._version import __version__
from ._volmesh import DEFAULT_RESOLUTION, VOLUME_TOLERANCE, MeshSummary, VolumeMesh, in_format, muscle_mesh, roots

__all__ = ["EXPORT_FORMATS", "SUFFIXES", "ExportResult", "export", "export_boundary", "export_volume",
           "export_febio", "export_exr", "export_usd_tetmesh", "check_suffix", "MUSCLE_MATERIAL_DEFAULTS",
           "ELASTIC_DEFAULTS", "gltf_rotation", "boundary_faces", "adequate_boundary", "read_febio_mesh"]

# FEBio "muscle material" (Blemker et al. 2005), in MPa with mm: Blemker's values
MUSCLE_MATERIAL_DEFAULTS = {"g1": 5.0e-4, "g2": 5.0e-4, "p1": 0.05, "p2": 6.6, "Lofl": 1.4, "smax": 0.3,
                            "lam_max": 1.4, "k": 0.5}
# Abaqus / CalculiX: a linear, transversely isotropic stand-in (MPa; axis 1 along the fibre); a user replaces it
ELASTIC_DEFAULTS = {"E_fibre": 0.5, "E_cross": 0.25, "nu_fibre": 0.4, "nu_cross": 0.45, "G_fibre": 0.1}
_UNITS_NOTE = "units: mm; frame: the document's"
_FEB_TYPE = {"hexahedron": "hex8", "wedge": "penta6", "tetra": "tet4"}
_INP_TYPE = {"hexahedron": "C3D8", "wedge": "C3D6", "tetra": "C3D4"}
# faces of the canonical cells, outward for a positive cell (to find the origin and insertion faces)
_FACES: dict[str, list[tuple[int, ...]]] = {
    "hexahedron": [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
    "wedge": [(0, 2, 1), (3, 4, 5), (0, 1, 4, 3), (1, 2, 5, 4), (2, 0, 3, 5)],
    "tetra": [(0, 2, 1), (0, 1, 3), (1, 2, 3), (0, 3, 2)]}


def _f(x) -> str:
    """Shortest round-trip text of a number (numpy scalars included)."""
    return repr(float(x))


def _header(muscle: Muscle, units: str = _UNITS_NOTE) -> str:
    return (f"Myosolid {__version__} export of '{muscle.muscle.get('name')}'; {units} "
            f"({muscle.frame.get('description', '')})")


def _bodies(muscle: Muscle, solids) -> list[str]:
    if solids is None:
        return roots(muscle)
    ids = [solids] if isinstance(solids, str) else list(solids)
    for i in ids:
        if i not in muscle.solids:
            raise ParameterError(f"solids: no solid {i!r}; the document has {', '.join(muscle.solids)}")
    if not ids:
        raise ParameterError("solids: need at least one solid id")
    return ids


# -------------------------------------------------------------------- boundary
def gltf_rotation(frame: dict, side: str | None = None) -> tuple[np.ndarray, str]:
    """Rotation from the document frame to glTF's (+Y up = superior, +Z = anterior, +X = the subject's left).

    Returns ``(R, how)``: rows of R are the document-frame vectors of glTF's X, Y and Z; ``how`` says
    whether the frame declared them. Two declared directions are enough; with fewer, document +z is taken
    as superior and +y as anterior, and ``how`` says so.
    """
    d = {n: frame_direction(frame, n, side) for n in ("left", "superior", "anterior")}
    known = [n for n, v in d.items() if v is not None]
    if len(known) < 2:
        return (np.array([[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]]),
                "assumed (+z superior, +y anterior: the frame declares too little)")
    L, S, A = d["left"], d["superior"], d["anterior"]
    # at most one is missing: the cross product of the other two
    if L is None and S is not None and A is not None:
        L = np.cross(S, A)
    elif S is None and A is not None and L is not None:
        S = np.cross(A, L)
    elif A is None and L is not None and S is not None:
        A = np.cross(L, S)
    return np.array([L, S, A], dtype=float), "declared"


def adequate_boundary(solid, resolution, *, tol: float = VOLUME_TOLERANCE, max_faces: int = 2_000_000, name="solid"):
    """The boundary mesh of a solid, refined per direction (1.5 times the segments along u, v or w, the one
    that helps most) until its enclosed volume is within ``tol`` of the solid's exact volume.

    Returns ``(trimesh.Trimesh, info)``; ``EXPORT_VOLUME_UNRESOLVED`` past ``max_faces``.
    """
    res = [int(r) for r in (resolution if isinstance(resolution, (list, tuple)) else (resolution,) * 3)]
    exact = solid.volume()
    mesh = solid.boundary_mesh(tuple(res))
    err = mesh.volume / exact - 1.0
    start = list(res)
    while abs(err) > tol:
        best = None
        for a in range(3):
            r = list(res)
            r[a] = max(r[a] + 1, math.ceil(1.5 * r[a]))
            cand = solid.boundary_mesh(tuple(r))
            if len(cand.faces) > max_faces:
                continue
            e = cand.volume / exact - 1.0
            if best is None or (abs(e), len(cand.faces)) < best[0]:
                best = ((abs(e), len(cand.faces)), r, cand, e)
        if best is None:
            raise MyosolidError(f"solid {name!r}: the boundary mesh stays {100 * err:+.2f} % off the exact volume at "
                                f"{max_faces} faces (need within {100 * tol:.2f} %)", code="EXPORT_VOLUME_UNRESOLVED")
        _, res, mesh, err = best
    return mesh, {"solid": name, "resolution": res, "faces": int(len(mesh.faces)), "volume_error": float(err),
                  "refined": res != start}


def _boundary_meshes(muscle: Muscle, ids: list[str], resolution):
    out, infos = [], []
    for sid in ids:
        rec = muscle.solids[sid]
        m, info = adequate_boundary(rec.solid, resolution, name=sid)
        m.metadata.update({"solid": sid, "fibre_group": rec.fibre_group or "whole"})
        out.append(m)
        infos.append(info)
    return out, infos


_GROUP_COLOURS = {"whole": (0.72, 0.25, 0.22), "posterior": (0.80, 0.30, 0.25), "anterior": (0.30, 0.45, 0.80),
                  "marginal": (0.35, 0.70, 0.40), "aponeurosis": (0.90, 0.88, 0.80)}


def _area_weighted_normals(mesh) -> np.ndarray:
    """Unit vertex normals of a trimesh: the sum of the incident faces' area vectors. Well conditioned where
    a solid's tessellation has slivers (a cap's tip, a collapsed edge), where weighting by corner angles is
    not; trimesh's own normal where the faces enclose no area at all."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    area = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], area)
    length = np.linalg.norm(n, axis=1)
    n[length > 0] /= length[length > 0, None]
    if not np.all(length > 0):
        n[length == 0] = mesh.vertex_normals[length == 0]
    return n


def export_boundary(muscle: Muscle, path, *, resolution=(4, 64, 64), solids=None) -> ExportResult:
    """Boundary meshes through trimesh: the whole muscle's surface, or the named solids as separate bodies.

    OBJ keeps one named object per body; STL and PLY merge the bodies (PLY with a per-face ``solid``
    index); mm and the document's frame. GLB follows glTF 2.0: metres, +Y up (:func:`gltf_rotation`),
    vertex normals, one material per fibre group, one node per body.
    """
    import trimesh

    path = Path(path)
    fmt = format_of(path, ("obj", "stl", "ply", "glb"))
    ids = _bodies(muscle, solids)
    meshes, infos = _boundary_meshes(muscle, ids, resolution)
    summary = [f"{len(ids)} {'bodies' if len(ids) > 1 else 'body'}: {', '.join(ids)}"
               + (" (separate bodies, as asked; they may overlap)" if solids is not None and len(ids) > 1 else "")]
    worst = max(infos, key=lambda i: abs(i["volume_error"]))
    summary.append(f"{sum(i['faces'] for i in infos)} triangles; "
                   f"worst enclosed volume {100 * worst['volume_error']:+.2f} % of exact ({worst['solid']})")
    details: dict = {"bodies": ids, "separate_bodies": solids is not None, "meshes": infos}
    if fmt == "glb":
        R, how = gltf_rotation(muscle.frame, muscle.muscle.get("side"))
        mirror = np.linalg.det(R) < 0
        scene = trimesh.Scene()
        materials = {}
        for sid, m in zip(ids, meshes, strict=True):
            g = m.metadata["fibre_group"]
            if g not in materials:
                rgb = _GROUP_COLOURS.get(g, (0.6, 0.6, 0.6))
                materials[g] = trimesh.visual.material.PBRMaterial(
                    name=g, baseColorFactor=[*rgb, 1.0], metallicFactor=0.0, roughnessFactor=0.8)
            faces = m.faces[:, ::-1] if mirror else m.faces
            gm = trimesh.Trimesh(m.vertices @ R.T * 1e-3, faces, process=False)
            gm.visual = trimesh.visual.TextureVisuals(material=materials[g])
            gm.vertex_normals = _area_weighted_normals(gm)  # type: ignore[method-assign]  # a property with a setter
            scene.add_geometry(gm, geom_name=sid, node_name=sid)
        scene.metadata["myosolid"] = {"units": "m (document mm x 0.001)", "up": "+Y superior",
                                      "forward": "+Z anterior", "frame": how, "generator": f"myosolid {__version__}",
                                      **muscle.licence()}
        data = scene.export(file_type="glb", include_normals=True)
        assert isinstance(data, bytes)  # a GLB export is bytes (typed as any export's)
        data = _glb_copyright(data, muscle.licence())
        summary.append(f"glTF: metres, +Y superior, +Z anterior, frame {how}; materials: {', '.join(materials)}")
        details.update({"frame": how, "materials": list(materials)})
    elif fmt == "obj":
        scene = trimesh.Scene()
        for sid, m in zip(ids, meshes, strict=True):
            scene.add_geometry(m, geom_name=sid, node_name=sid)
        data = scene.export(file_type="obj")
    else:
        merged = trimesh.util.concatenate(meshes)
        assert isinstance(merged, trimesh.Trimesh)  # concatenated Trimesh bodies (typed as any Geometry)
        if fmt == "ply":
            merged.face_attributes["solid"] = np.concatenate(
                [np.full(len(m.faces), i, dtype=np.int32) for i, m in enumerate(meshes)])
        data = merged.export(file_type=fmt)
    atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode())
    return ExportResult(path, summary, details)


# ------------------------------------------------------------------ volumetric
def boundary_faces(vm: VolumeMesh, node_set: str) -> dict:
    """Faces (outward, canonical numbering) of the cells whose nodes all lie in a node set: ``{"quad": ..,
    "triangle": ..}``."""
    inset = np.zeros(len(vm.points), dtype=bool)
    inset[vm.point_sets[node_set]] = True
    quads: list[np.ndarray] = []
    tris: list[np.ndarray] = []
    for t, c in vm.cells.items():
        for f in _FACES[t]:
            nodes = c[:, list(f)]
            keep = inset[nodes].all(axis=1)
            (quads if len(f) == 4 else tris).append(nodes[keep])
    out: dict[str, np.ndarray] = {}
    if quads and sum(len(q) for q in quads):
        out["quad"] = np.concatenate(quads)
    if tris and sum(len(q) for q in tris):
        out["triangle"] = np.concatenate(tris)
    return out


def _check_read_back(points, cells: dict, fmt: str, summary: MeshSummary, path: Path) -> None:
    """The written file, read through its format's own convention: no non-positive element, same volume."""
    q = element_quality(points, cells, fmt)
    if not q.positive:
        assert q.first_nonpositive is not None  # set whenever an element is not positive
        t, i = q.first_nonpositive
        raise MyosolidError(f"{path}: read back as {fmt}, {q.n_nonpositive} elements are not positive (first: {t} "
                            f"{i}); nothing was written", code="EXPORT_ELEMENT_INVERTED")
    want = sum(b["mesh_volume_mm3"] for b in summary.bodies)
    if abs(q.volume - want) > 1e-6 * want:
        raise MyosolidError(f"{path}: read back as {fmt}, the mesh volume is {q.volume} mm^3, not {want}",
                            code="EXPORT_ELEMENT_INVERTED")


def _glb_copyright(glb: bytes, licence: dict) -> bytes:
    """A GLB with glTF's own ``asset.copyright`` set to the document's licence and attribution."""
    if not licence:
        return glb
    import struct
    length = struct.unpack_from("<I", glb, 12)[0]
    gltf = json.loads(glb[20:20 + length])
    gltf["asset"]["copyright"] = " ".join(licence[k] for k in ("license", "attribution") if k in licence)
    chunk = json.dumps(gltf, separators=(",", ":")).encode()
    chunk += b" " * (-len(chunk) % 4)                       # JSON chunks are padded with spaces to 4 bytes
    rest = glb[20 + length:]
    return struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(chunk) + len(rest)) + struct.pack("<I4s", len(chunk),
                                                                                         b"JSON") + chunk + rest


def _sidecar(muscle: Muscle, vm: VolumeMesh, summary: MeshSummary, kind: str, resolution, fmt: str) -> dict:
    return {"generator": f"myosolid {__version__}", **muscle.licence(), "units": "mm", "frame": muscle.frame,
            "node_order": fmt,
            "fibre_groups": vm.groups, "solids": vm.solids, "bodies": vm.bodies, "kind": kind,
            "resolution": list(resolution), "mesh": summary.as_dict(),
            "grid_lines": {b: {"u": [float(x) for x in g[0]], "v": [float(x) for x in g[1]],
                               "w": [float(x) for x in g[2]]} for b, g in zip(vm.bodies, vm.grids, strict=True)},
            "cell_data": {"fiber": "unit fibre direction of the region's solid at the cell's centre",
                          "cross_fiber": "unit, the region's dV/du made orthogonal to the fibre",
                          "fibre_group": "index in fibre_groups", "solid_id": "index in solids (the region's solid)",
                          "body": "index in bodies", "grid_cell": "index i + n_u (j + n_v k) of the grid cell "
                          "(i, j, k) of the body, between the grid_lines i and i + 1 along u (j, k along v, w)"},
            "point_data": {"uvw": "parameters of the node in its body", "fiber": "unit dV/dw of the body at the node"},
            "point_sets": {k: len(v) for k, v in vm.point_sets.items()},
            **({"link_node_sets": {k: [int(i) for i in v] for k, v in vm.point_sets.items() if k.startswith("link")},
                "links": "linked parts are one body: in each link the b cap's nodes (link<i>_b, 0-based) lie on "
                         "the a cap's faces (link<i>_a) and should be tied to them"}
               if "link1_a" in vm.point_sets else {})}


POOR_SCALED_JACOBIAN = 0.05


def _summary_lines(summary: MeshSummary, vm: VolumeMesh, fmt: str = "") -> list[str]:
    lines = summary.lines()
    if "link1_a" in vm.point_sets:
        lines.append("linked parts (one body): tied at their joined caps (*TIE)" if fmt == "abaqus" else
                     "warning: linked parts (one body) are written as separate meshes whose joined caps lie in one "
                     "plane but are not tied in this format (the node sets link<i>_a and link<i>_b are in the "
                     "sidecar); the Abaqus / CalculiX export (.inp) ties them")
    b = min(summary.bodies, key=lambda b: b["min_scaled_jacobian"])
    worst = b["min_scaled_jacobian"]
    if worst < POOR_SCALED_JACOBIAN:
        where = (f" in body {b['solid']}, at (u, v, w) = ({', '.join(f'{x:.3g}' for x in b['worst_at_uvw'])}),"
                 if b.get("worst_at_uvw") else "")
        tets = "tetra" in vm.cells
        lines.append(f"warning: the worst element{where} has a scaled Jacobian of {worst:.2g}: positive, but poorly "
                     "shaped (a thin wedge at the axis, a cell where the solid itself is thin and sheared, as at a "
                     "tapering tip" + (", or a sliver of the tetrahedral split; hexahedra (--kind hex) are better "
                                       "shaped)" if tets else "); check that your solver accepts such elements"))
    if summary.separate_bodies and len(vm.bodies) > 1:
        lines.append("separate bodies, as asked: " + ", ".join(vm.bodies) + " (they may overlap)")
    return lines


def _write_gmsh(vm: VolumeMesh, tmp: Path) -> None:
    import meshio

    cells = in_format(vm.cells, "gmsh")
    blocks, phys, geo, fib, cross = [], [], [], [], []
    for t in cells:
        for gi in range(len(vm.groups)):
            sel = vm.cell_data["fibre_group"][t] == gi
            if sel.any():
                blocks.append((t, cells[t][sel]))
                fib.append(vm.cell_data["fiber"][t][sel])
                cross.append(vm.cell_data["cross_fiber"][t][sel])
                phys.append(np.full(int(sel.sum()), gi + 1, dtype=np.int32))
    n3 = len(blocks)
    field_data = {g: np.array([i + 1, 3]) for i, g in enumerate(vm.groups)}
    entity = [(3, i + 1) for i in range(n3)]
    for k, name in enumerate(("origin", "insertion")):
        tag = len(vm.groups) + 1 + k
        for t, f in boundary_faces(vm, name).items():
            blocks.append((t, f))
            entity.append((2, len(blocks) - n3))   # a surface entity per face set and cell type
            phys.append(np.full(len(f), tag, dtype=np.int32))
            fib.append(np.zeros((len(f), 3)))
            cross.append(np.zeros((len(f), 3)))
        field_data[name] = np.array([tag, 2])
    # Gmsh lists nodes by the entity they are classified on: a face node on its surface, any other node on the
    # first volume using it; every entity keeps at least one node (meshio builds $Entities from the nodes)
    dim_tags = np.zeros((len(vm.points), 2), dtype=np.int64)
    for i in reversed(range(len(blocks))):
        if entity[i][0] == 3:
            dim_tags[blocks[i][1].ravel()] = entity[i]
    for i in range(n3, len(blocks)):
        dim_tags[blocks[i][1].ravel()] = entity[i]
    key = dim_tags[:, 0] * (len(blocks) + 1) + dim_tags[:, 1]
    count = dict(zip(*np.unique(key, return_counts=True), strict=True))
    for i, (_t, c) in enumerate(blocks):
        mine = entity[i][0] * (len(blocks) + 1) + entity[i][1]
        if count.get(mine, 0):
            continue
        for node in np.unique(c):
            if count[key[node]] > 1:
                count[key[node]] -= 1
                key[node], dim_tags[node] = mine, entity[i]
                count[mine] = 1
                break
    geo = [np.full(len(c), entity[i][1], dtype=np.int32) for i, (t, c) in enumerate(blocks)]
    mesh = meshio.Mesh(vm.points, blocks, point_data={"gmsh:dim_tags": dim_tags},
                       cell_data={"gmsh:physical": phys, "gmsh:geometrical": geo, "fiber": fib, "cross_fiber": cross},
                       field_data=field_data)
    meshio.write(str(tmp), mesh, file_format="gmsh", binary=True)  # Gmsh 4.1 (binary: exact floats)


def _inp_number(x: float) -> str:
    """At most 19 characters: CalculiX reads a real from 20 and silently truncates longer ones."""
    return f"{float(x):.12g}"


# element faces in Abaqus's numbering (S1, S2, ...), as node positions in Abaqus's node order
_INP_FACES: dict[str, list[tuple[int, ...]]] = {
    "hexahedron": [(0, 1, 2, 3), (4, 5, 6, 7), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)],
    "wedge": [(0, 1, 2), (3, 4, 5), (0, 3, 4, 1), (1, 4, 5, 2), (2, 5, 3, 0)],
    "tetra": [(0, 1, 2), (0, 3, 1), (1, 3, 2), (2, 3, 0)]}


def _abaqus_ties(vm: VolumeMesh, cells: dict) -> list[str]:
    """One *TIE per link of linked parts: the b part's cap nodes (slave) tied to the a part's cap faces
    (master), so that the parts deform as one body (the caps lie in one plane; the meshes do not conform)."""
    out: list[str] = []
    n = 1
    while f"link{n}_a" in vm.point_sets:
        master = np.zeros(len(vm.points), dtype=bool)
        master[vm.point_sets[f"link{n}_a"]] = True
        faces, first = [], 1          # elements are numbered type by type, from 1 (as _write_abaqus writes them)
        for t, c in cells.items():
            hits = [(e, k) for k, f in enumerate(_INP_FACES[t], start=1)
                    for e in np.flatnonzero(master[c[:, list(f)]].all(axis=1))]
            faces += [f"{first + int(e)}, S{k}" for e, k in sorted(hits)]
            first += len(c)
        slave = np.sort(vm.point_sets[f"link{n}_b"])
        # the slave nodes lie in the master's plane; in it, within a fraction of the master's cell size
        pts = vm.points[vm.point_sets[f"link{n}_a"]]
        reach = float(np.ptp(pts, axis=0).max()) * 0.05
        out += [f"** link {n}: the parts are one body, tied at the joined caps"]
        for side, nodes in (("A", np.sort(vm.point_sets[f"link{n}_a"])), ("B", slave)):
            out += [f"*NSET, NSET=LINK{n}_{side}"]
            out += [", ".join(str(int(i) + 1) for i in nodes[j:j + 16]) for j in range(0, len(nodes), 16)]
        out += [f"*SURFACE, NAME=LINK{n}_B_NODES, TYPE=NODE", f"LINK{n}_B",
                f"*SURFACE, NAME=LINK{n}_A_FACES, TYPE=ELEMENT", *faces,
                f"*TIE, NAME=LINK{n}, POSITION TOLERANCE={_inp_number(reach)}", f"LINK{n}_B_NODES, LINK{n}_A_FACES"]
        n += 1
    return out


def _write_abaqus(muscle: Muscle, vm: VolumeMesh, tmp: Path, elastic: dict) -> None:
    """Abaqus / CalculiX input: nodes, elements by type, element sets per fibre group, origin and insertion
    node sets, per-element fibre axes (a *DISTRIBUTION behind one *ORIENTATION), one material per group."""
    cells = in_format(vm.cells, "abaqus")
    out = [f"** {_header(muscle)}", "** node order: Abaqus (C3D8, C3D6, C3D4); local axis 1 = fibre, 2 = cross-fibre",
           "*HEADING", f"Myosolid export of {identifier(muscle.muscle.get('name'), fallback='muscle')}",
           "*NODE, NSET=NALL"]
    out += [f"{i + 1}, {_inp_number(p[0])}, {_inp_number(p[1])}, {_inp_number(p[2])}"
            for i, p in enumerate(vm.points)]
    eid = 0
    ids_by_group: dict = {g: [] for g in vm.groups}
    axis_blocks = []
    for t, c in cells.items():
        out.append(f"*ELEMENT, TYPE={_INP_TYPE[t]}, ELSET=E{_INP_TYPE[t]}")
        grp = vm.cell_data["fibre_group"][t]
        for row, g in zip(c, grp, strict=True):
            eid += 1
            out.append(", ".join([str(eid)] + [str(int(n) + 1) for n in row]))
            ids_by_group[vm.groups[g]].append(eid)
        axis_blocks.append(np.hstack([vm.cell_data["fiber"][t], vm.cell_data["cross_fiber"][t]]))
    axes = np.concatenate(axis_blocks)

    def id_lines(ids):
        return [", ".join(str(int(i)) for i in ids[k:k + 16]) for k in range(0, len(ids), 16)]

    for g, ids in ids_by_group.items():
        if ids:
            out.append(f"*ELSET, ELSET={identifier(g, prefix='g_').upper()}")
            out += id_lines(ids)
    for name in ("origin", "insertion"):
        out.append(f"*NSET, NSET={name.upper()}")
        out += id_lines(np.sort(vm.point_sets[name]) + 1)
    out += _abaqus_ties(vm, cells)
    # per-element local axes: point a on axis 1 (the fibre), point b in the 1-2 plane (cross-fibre); Abaqus
    # reads the table's layout, CalculiX skips that card (with a warning) and reads the same data lines
    out += ["** *DISTRIBUTION TABLE is for Abaqus; CalculiX skips it with a warning and reads the same axes",
            "*DISTRIBUTION TABLE, NAME=FIBRE_AXES_TABLE", "COORD3D, COORD3D",
            "*DISTRIBUTION, NAME=FIBRE_AXES, LOCATION=ELEMENT, TABLE=FIBRE_AXES_TABLE",
            ", 1., 0., 0., 0., 1., 0."]
    out += [f"{i + 1}, " + ", ".join(_inp_number(x) for x in a) for i, a in enumerate(axes)]
    out += ["*ORIENTATION, NAME=FIBRE, SYSTEM=RECTANGULAR", "FIBRE_AXES"]
    e = elastic
    for g, ids in ids_by_group.items():
        if not ids:
            continue
        name = identifier(g, prefix="g_").upper()
        # E1 E2 E3 nu12 nu13 nu23 G12 G13 / G23 (1 = fibre); G23 from the isotropic cross-section
        out += [f"*MATERIAL, NAME=M_{name}", "*ELASTIC, TYPE=ENGINEERING CONSTANTS",
                ", ".join(_inp_number(x) for x in (e["E_fibre"], e["E_cross"], e["E_cross"], e["nu_fibre"],
                                                   e["nu_fibre"], e["nu_cross"], e["G_fibre"], e["G_fibre"])),
                _inp_number(e["E_cross"] / (2 * (1 + e["nu_cross"]))),
                f"*SOLID SECTION, ELSET={name}, MATERIAL=M_{name}, ORIENTATION=FIBRE", ""]
    tmp.write_text("\n".join(out) + "\n", encoding="utf-8")   # the caller's temporary name (replacing)


def export_volume(muscle: Muscle, path, *, resolution=DEFAULT_RESOLUTION, kind: str = "hex", solids=None,
                  elastic: dict | None = None, volume_tolerance: float = VOLUME_TOLERANCE) -> ExportResult:
    """Volumetric mesh with fibres: ``.vtu`` (VTK), ``.msh`` (Gmsh 4.1) or ``.inp`` (Abaqus / CalculiX).

    One conforming body with fibre-group regions by default (``solids`` for separate bodies). Gmsh: a
    physical volume per fibre group and physical surfaces ``origin`` and ``insertion``. Abaqus: element
    sets per group, ``ORIGIN`` and ``INSERTION`` node sets, fibre axes per element and a linear
    transversely isotropic material per group (:data:`ELASTIC_DEFAULTS`, MPa). A JSON sidecar
    ``<file>.json`` names the groups and solids of the integer cell data and gives the mesh summary.
    ``volume_tolerance``: how far the mesh volume may be from the solid's exact one (a fraction).
    """
    import meshio

    path = Path(path)
    fmt = {"vtu": "vtk", "msh": "gmsh", "inp": "abaqus"}[format_of(path, ("vtu", "msh", "inp"))]
    vm, summary = muscle_mesh(muscle, resolution, kind=kind, solids=_bodies(muscle, solids) if solids else None,
                              tol=volume_tolerance)
    with replacing(path) as tmp:
        if fmt == "gmsh":
            _write_gmsh(vm, tmp)
        elif fmt == "abaqus":
            _write_abaqus(muscle, vm, tmp, dict(ELASTIC_DEFAULTS, **(elastic or {})))
        else:
            mesh = vm.to_meshio("vtk")
            mesh.point_sets = {}
            meshio.write(str(tmp), mesh, file_format="vtu")
        back = meshio.read(str(tmp), file_format={"vtk": "vtu", "gmsh": "gmsh", "abaqus": "abaqus"}[fmt])
        cells: dict[str, np.ndarray] = {}
        for block in back.cells:
            if block.type in ("hexahedron", "wedge", "tetra"):
                cells[block.type] = np.concatenate([cells[block.type], block.data]) if block.type in cells \
                    else block.data
        _check_read_back(back.points, cells, fmt, summary, path)
    atomic_write_text(path.with_name(path.name + ".json"),
                      json.dumps(_sidecar(muscle, vm, summary, kind, resolution, fmt), indent=2) + "\n")
    return ExportResult(path, _summary_lines(summary, vm, fmt), summary.as_dict())


# ----------------------------------------------------------------------- FEBio
def _feb_missing(path, what: str) -> ParameterError:
    return ParameterError(f"{path}: read back as febio, the file has no {what}; need a FEBio 4.0 model")


def _feb_child(parent: ET.Element, tag: str, path) -> ET.Element:
    """The first ``tag`` child of ``parent`` (a file could lack it: refused by name)."""
    child = parent.find(tag)
    if child is None:
        raise _feb_missing(path, f"<{tag}> in <{parent.tag}>")
    return child


def _feb_text(e: ET.Element, path) -> str:
    if e.text is None:
        raise _feb_missing(path, f"text in a <{e.tag}>")
    return e.text


def _feb_attr(e: ET.Element, name: str, path) -> str:
    value = e.get(name)
    if value is None:
        raise _feb_missing(path, f"{name} attribute on a <{e.tag}>")
    return value


def read_febio_mesh(path) -> tuple[np.ndarray, dict, dict]:
    """Nodes, elements ``{meshio type: (n, k) zero-based}`` and ``mat_axis`` ``{elem_set: (a, d)}`` of a .feb."""
    root = ET.parse(path).getroot()
    mesh = _feb_child(root, "Mesh", path)
    nodes = _feb_child(mesh, "Nodes", path)
    ids = [int(_feb_attr(n, "id", path)) for n in nodes]
    pts = np.array([[float(x) for x in _feb_text(n, path).split(",")] for n in nodes])
    index = np.full(max(ids) + 1, -1)
    index[ids] = np.arange(len(ids))
    back = {v: k for k, v in _FEB_TYPE.items()}
    cells: dict = {}
    for part in mesh.findall("Elements"):
        t = back[_feb_attr(part, "type", path)]
        c = np.array([[index[int(x)] for x in _feb_text(e, path).split(",")] for e in part])
        cells[t] = np.concatenate([cells[t], c]) if t in cells else c
    axes = {}
    data = root.find("MeshData")
    for ed in (data.findall("ElementData") if data is not None else []):
        if ed.get("type") == "mat_axis":
            a = np.array([[float(x) for x in _feb_text(_feb_child(e, "a", path), path).split(",")] for e in ed])
            d = np.array([[float(x) for x in _feb_text(_feb_child(e, "d", path), path).split(",")] for e in ed])
            axes[_feb_attr(ed, "elem_set", path)] = (a, d)
    return pts, cells, axes


def export_febio(muscle: Muscle, path, *, resolution=DEFAULT_RESOLUTION, kind: str = "hex", solids=None,
                 material: dict | None = None, volume_tolerance: float = VOLUME_TOLERANCE) -> ExportResult:
    """FEBio 4.0 model: nodes, one ``Elements`` part per fibre group and cell type, solid domains,
    per-element ``mat_axis`` (a = fibre, d = cross-fibre), origin and insertion node sets, a ``muscle
    material`` per group (mm, MPa). Built as an XML tree; read back and checked before it takes its name."""
    path = Path(path)
    vm, summary = muscle_mesh(muscle, resolution, kind=kind, solids=_bodies(muscle, solids) if solids else None,
                              tol=volume_tolerance)
    mat = dict(MUSCLE_MATERIAL_DEFAULTS, **(material or {}))
    cells = in_format(vm.cells, "febio")
    root = ET.Element("febio_spec", version="4.0")
    root.append(ET.Comment(f" {_header(muscle)}; node order: FEBio ({', '.join(_FEB_TYPE.values())}) "))
    ET.SubElement(root, "Module", type="solid")
    materials = ET.SubElement(root, "Material")
    for i, g in enumerate(vm.groups):
        m = ET.SubElement(materials, "material", id=str(i + 1), name=g, type="muscle material")
        for k, v in mat.items():
            ET.SubElement(m, k).text = _f(v)
    mesh = ET.SubElement(root, "Mesh")
    nodes = ET.SubElement(mesh, "Nodes", name="all")
    for n, p in enumerate(vm.points.tolist()):
        ET.SubElement(nodes, "node", id=str(n + 1)).text = f"{p[0]!r},{p[1]!r},{p[2]!r}"
    eid = 1
    parts = []
    for gi, g in enumerate(vm.groups):
        for t, c in cells.items():
            sel = np.flatnonzero(vm.cell_data["fibre_group"][t] == gi)
            if not sel.size:
                continue
            name = g if len(cells) == 1 else f"{g}_{_FEB_TYPE[t]}"
            part = ET.SubElement(mesh, "Elements", type=_FEB_TYPE[t], name=name)
            for row in c[sel]:
                ET.SubElement(part, "elem", id=str(eid)).text = ",".join(str(int(x) + 1) for x in row)
                eid += 1
            parts.append((name, g, t, sel))
    for name in ("origin", "insertion"):
        ET.SubElement(mesh, "NodeSet", name=name).text = ",".join(str(int(i) + 1) for i in vm.point_sets[name])
    domains = ET.SubElement(root, "MeshDomains")
    for name, g, _t, _sel in parts:
        ET.SubElement(domains, "SolidDomain", name=name, mat=g)
    data = ET.SubElement(root, "MeshData")
    for name, _g, t, sel in parts:
        ed = ET.SubElement(data, "ElementData", type="mat_axis", elem_set=name)
        a, d = vm.cell_data["fiber"][t][sel], vm.cell_data["cross_fiber"][t][sel]
        for lid, (x, y) in enumerate(zip(a.tolist(), d.tolist(), strict=True), 1):
            e = ET.SubElement(ed, "elem", lid=str(lid))
            ET.SubElement(e, "a").text = f"{x[0]!r},{x[1]!r},{x[2]!r}"
            ET.SubElement(e, "d").text = f"{y[0]!r},{y[1]!r},{y[2]!r}"
    ET.indent(root, space="\t")
    with replacing(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="ISO-8859-1", xml_declaration=True)
        pts, back, axes = read_febio_mesh(tmp)
        _check_read_back(pts, back, "febio", summary, path)
        for name, (a, d) in axes.items():
            if not (np.allclose(np.linalg.norm(a, axis=1), 1, atol=1e-9)
                    and np.allclose(np.einsum("nd,nd->n", a, d), 0, atol=1e-9)):
                raise MyosolidError(f"{path}: mat_axis of {name} is not unit and orthogonal", code="EXPORT_AXES")
    atomic_write_text(path.with_name(path.name + ".json"),
                      json.dumps(_sidecar(muscle, vm, summary, kind, resolution, "febio"), indent=2) + "\n")
    return ExportResult(path, _summary_lines(summary, vm), summary.as_dict())


# ------------------------------------------------------------------------- EXR
def export_exr(muscle: Muscle, path, *, resolution=(9, 32, 17), solids=None) -> ExportResult:
    """Bake position (mm), unit fibre direction and det J of solids on a (u, v, w) grid into an EXR image.

    One part per body (the root solids by default; ``solids`` names others), named by solid id. Layout
    (documented in the spec): width n_v, height n_u * n_w; pixel (x = j, y = k n_u + i) holds the node
    (u_i, v_j, w_k) of uniform grids (v excludes 1 when periodic). Channels, 32-bit float: ``P.X P.Y P.Z``,
    ``F.X F.Y F.Z``, ``J``. Header attributes give the grid, units and solid.
    """
    import OpenEXR

    path = Path(path)
    ids = _bodies(muscle, solids)
    nu, nv, nw = (int(r) for r in resolution)
    parts = []
    for sid in ids:
        s = muscle.solids[sid].solid
        u = np.linspace(0, 1, nu)
        v = np.arange(nv) / nv if s.periodic[1] else np.linspace(0, 1, nv)
        w = np.linspace(0, 1, nw)
        g = np.stack(np.meshgrid(u, v, w, indexing="ij"), -1)
        x, J = s.position_and_jacobian(g.reshape(-1, 3))
        det = np.linalg.det(J)
        f = J[:, :, 2] / np.linalg.norm(J[:, :, 2], axis=1, keepdims=True)
        f[~np.all(np.isfinite(f), axis=1)] = 0.0

        def img(a):  # (nu, nv, nw) -> (nw * nu, nv) rows y = k nu + i
            return np.ascontiguousarray(a.reshape(nu, nv, nw).transpose(2, 0, 1).reshape(nw * nu, nv),
                                        dtype=np.float32)

        chans = {f"P.{c}": img(x[:, a]) for a, c in enumerate("XYZ")}
        chans |= {f"F.{c}": img(f[:, a]) for a, c in enumerate("XYZ")}
        chans["J"] = img(det)
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
                  "myosolid_grid": f"{nu} {nv} {nw}", "myosolid_units": "mm", "myosolid_solid": sid,
                  "myosolid_layout": "x = v index, y = w index * n_u + u index"}
        parts.append(OpenEXR.Part(header, chans, name=sid))
    with replacing(path) as tmp, OpenEXR.File(parts) as out:
        out.write(str(tmp))
    return ExportResult(path, [f"{len(ids)} part{'s' if len(ids) > 1 else ''}: {', '.join(ids)}; grid {nu}x{nv}x{nw}"],
                        {"bodies": ids})


# ------------------------------------------------------------------- USD tets
def export_usd_tetmesh(muscle: Muscle, path, *, resolution=DEFAULT_RESOLUTION, solids=None,
                       volume_tolerance: float = VOLUME_TOLERANCE) -> ExportResult:
    """A USD stage with one ``TetMesh`` per body: a ``GeomSubset`` (family ``fibreGroup``) per fibre group,
    per-tet ``fiber`` and per-point ``fiberPoint`` primvars, ``solidId``; beside it a display ``Mesh`` of its
    surface; mm, metersPerUnit 0.001, the document's frame."""
    from pxr import Kind, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    vm, summary = muscle_mesh(muscle, resolution, kind="tet", solids=_bodies(muscle, solids) if solids else None,
                              tol=volume_tolerance)
    q = element_quality(vm.points, vm.cells, "gmsh")
    if not q.positive:  # USD tets have no convention of their own beyond the right-handed one checked here
        raise MyosolidError(f"{path}: {q.n_nonpositive} tetrahedra are not positive", code="EXPORT_ELEMENT_INVERTED")
    with replacing(path, exists=False) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageMetersPerUnit(stage, 0.001)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        root = UsdGeom.Xform.Define(stage, "/Muscle")
        stage.SetDefaultPrim(root.GetPrim())
        Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
        tets = vm.cells["tetra"]
        body = vm.cell_data["body"]["tetra"]
        for bi, bid in enumerate(vm.bodies):
            sel = np.flatnonzero(body == bi)
            used, local = np.unique(tets[sel], return_inverse=True)
            t = local.reshape(-1, 4)
            tm = UsdGeom.TetMesh.Define(stage, f"/Muscle/{prim_name(bid)}")
            pts = vm.points[used]
            tm.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
            tm.CreateTetVertexIndicesAttr().Set(Vt.Vec4iArray.FromNumpy(t.astype(np.int32)))
            surf = UsdGeom.TetMesh.ComputeSurfaceFaces(tm, Usd.TimeCode.Default())
            tm.CreateSurfaceFaceVertexIndicesAttr().Set(surf)
            ext = Vt.Vec3fArray.FromNumpy(np.array([pts.min(0), pts.max(0)], dtype=np.float32))
            tm.CreateExtentAttr().Set(ext)
            pv = UsdGeom.PrimvarsAPI(tm)
            pv.CreatePrimvar("fiber", Sdf.ValueTypeNames.Float3Array, UsdGeom.Tokens.uniform).Set(
                Vt.Vec3fArray.FromNumpy(vm.cell_data["fiber"]["tetra"][sel].astype(np.float32)))
            pv.CreatePrimvar("fiberPoint", Sdf.ValueTypeNames.Float3Array, UsdGeom.Tokens.vertex).Set(
                Vt.Vec3fArray.FromNumpy(vm.point_data["fiber"][used].astype(np.float32)))
            pv.CreatePrimvar("solidId", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform).Set(
                Vt.IntArray.FromNumpy(vm.cell_data["solid_id"]["tetra"][sel].astype(np.int32)))
            grp = vm.cell_data["fibre_group"]["tetra"][sel]
            for gi, g in enumerate(vm.groups):
                members = np.flatnonzero(grp == gi)
                if members.size:
                    UsdGeom.Subset.CreateGeomSubset(tm, identifier(g, prefix="g_"), UsdGeom.Tokens.tetrahedron,
                                                    Vt.IntArray.FromNumpy(members.astype(np.int32)), "fibreGroup",
                                                    UsdGeom.Tokens.partition)
            UsdGeom.Subset.SetFamilyType(tm, "fibreGroup", UsdGeom.Tokens.partition)
            disp = UsdGeom.Mesh.Define(stage, f"/Muscle/{prim_name(bid)}_display")
            disp.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
            faces = np.asarray(surf).reshape(-1, 3)
            disp.CreateFaceVertexCountsAttr().Set(Vt.IntArray([3] * len(faces)))
            disp.CreateFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces.astype(np.int32).ravel()))
            disp.CreateExtentAttr().Set(ext)
        stage.GetRootLayer().Save()
        del stage
    return ExportResult(path, _summary_lines(summary, vm), summary.as_dict())


# -------------------------------------------------------------------- dispatch
def export(muscle: Muscle, fmt: str, path, **kw) -> ExportResult:
    """Write ``muscle`` as format ``fmt`` (see :data:`EXPORT_FORMATS`) to ``path``, whose suffix must agree."""
    import inspect

    check_suffix(fmt, path)
    writers: dict[str, Callable[..., object]] = {
        "obj": export_boundary, "stl": export_boundary, "ply": export_boundary, "glb": export_boundary,
        "vtu": export_volume, "msh": export_volume, "inp": export_volume, "usd": export_usd,
        "osim": export_opensim, "mjcf": export_mujoco, "feb": export_febio, "exr": export_exr,
        "usd-tetmesh": export_usd_tetmesh}
    writer = writers[fmt]
    takes = inspect.signature(writer).parameters
    wrong = sorted(k for k in kw if k not in takes)
    if wrong:     # before any work, not a bare TypeError from the writer
        raise ParameterError(f"{', '.join(wrong)}: does not apply to {fmt} exports (they take "
                             f"{', '.join(k for k in takes if k not in ('muscle', 'path')) or 'no options'})")
    if fmt == "usd":
        register()
        out = Path(export_usd(muscle, path, **kw))
        return ExportResult(out, [f"wrote {out.name}: the muscle's solids as a Myosolid USD stage (lossless)"],
                            {"solids": list(muscle.solids)})
    return cast(ExportResult, writer(muscle, path, **kw))
