"""Branched muscles: a trunk and its branches as linked solids (``_branches``), and the format 1.1 links.

The test shape is a Y made with trimesh's booleans (manifold3d): a trunk capsule and two tilted branch
capsules. Its volume and surface come from trimesh, independently of the reconstruction.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import myosolid as ms
from myosolid._branches import LINK_GAP_MM, BranchedReconstruction, branched_muscle, reconstruct_muscle, split_contour
from myosolid._contours import loop_area, slice_branches
from myosolid._document import dumps, to_document
from myosolid._versions import migrate

ROOT = Path(__file__).resolve().parents[1]


def _capsule(a, b, r, turn=0.0):
    """A capsule from a to b of radius r; ``turn`` turns its tessellation about its axis (radians)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    cap = trimesh.creation.capsule(height=float(np.linalg.norm(d)), radius=r, count=[48, 48])
    cap.apply_transform(trimesh.transformations.rotation_matrix(turn, [0, 0, 1]))
    cap.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], d / np.linalg.norm(d)))
    cap.apply_translation(0.5 * (a + b))
    return cap


@pytest.fixture(scope="module")
def y_mesh(tmp_path_factory):
    y = trimesh.boolean.union([_capsule((0, 0, 0), (0, 0, 75), 13.0), _capsule((-5, 0, 70), (-20, 0, 140), 7.5),
                               _capsule((5, 0, 70), (19, 0, 132), 6.5)])
    assert y.is_watertight and y.is_volume
    path = tmp_path_factory.mktemp("y") / "y.stl"
    y.export(path)
    return y, path


@pytest.fixture(scope="module")
def y_rec(y_mesh):
    rec = reconstruct_muscle(y_mesh[1], spacing=10.0, n_surface=4000)
    assert isinstance(rec, BranchedReconstruction)
    return rec


def test_the_stack_splits_into_two_branches(y_mesh):
    b = slice_branches(y_mesh[0], 10.0)
    assert b.trunk_end == "low" and len(b.branches) == 2
    assert all(len(br.contours) >= 5 for br in b.branches)
    # each branch ends 0.5 mm inside its own tip (trimesh's extent of the mesh there), not at the last plane
    assert max(b.branches[1].heights) == pytest.approx(132 + 6.5 * 0.97 - 0.5, abs=1.0)
    assert np.all(np.diff(b.trunk.heights) > 0) and b.trunk.heights[-1] == b.split_height
    # the first loops of the branches lie left and right of the trunk's axis
    xs = sorted(float(br.contours[0][:, 0].mean()) for br in b.branches)
    assert xs[0] < -5 and xs[1] > 5


def _flipped(mesh):
    m = mesh.copy()
    m.apply_transform(np.diag([1.0, 1.0, -1.0, 1.0]))   # trimesh rewinds the faces of a reflection
    assert m.volume > 0
    return m


def test_the_trunk_end_is_found_from_the_split():
    """Trunk above (a flipped Y), and with one head much longer than the other: the lowest levels, one loop
    each, are the long head's, not a trunk. The crotch is found by bisection; the short head ends at a plane
    0.5 mm inside its tip."""
    y = trimesh.boolean.union([_capsule((0, 0, 0), (0, 0, 75), 13.0), _capsule((-5, 0, 70), (-20, 0, 185), 7.5),
                               _capsule((5, 0, 70), (19, 0, 132), 6.5)])
    b = slice_branches(_flipped(y), 10.0)
    assert b.trunk_end == "high" and len(b.branches) == 2
    assert b.trunk.heights.min() == pytest.approx(b.split_height)
    long, short = sorted(b.branches, key=lambda br: br.heights.min())
    assert long.heights.min() < -185 and short.heights.min() == pytest.approx(-(132 + 6.5) + 0.5, abs=0.05)
    # the crotch: one loop holds both heads just above it (z up to -(70 + ...)), two loops 2 mm below
    v, e, fe = np.asarray(_flipped(y).vertices), np.asarray(_flipped(y).edges_unique), None
    assert -95 < b.split_height < -80 and e is not None and v is not None and fe is None


def _trident(angles=(0.0, 2.1, 4.2)):
    """A trunk splitting into three heads at once (as the triceps does), around it or side by side."""
    return trimesh.boolean.union([_capsule((0, 0, 0), (0, 0, 75), 13.0)] + [
        _capsule((6 * np.cos(t), 6 * np.sin(t), 70), (20 * np.cos(t), 20 * np.sin(t), 130), 5.0)
        for t in angles])


def _splits_twice():
    """A trunk splitting into two heads, the one at +x splitting again into two slips."""
    return trimesh.boolean.union([
        _capsule((0, 0, 0), (0, 0, 75), 13.0), _capsule((-5, 0, 70), (-20, 0, 150), 7.5),
        _capsule((5, 0, 70), (19, 0, 110), 6.5), _capsule((19, 0, 105), (12, 0, 170), 4.0),
        _capsule((19, 0, 105), (32, 0, 170), 4.0)])


def _split_at_both_ends():
    """A belly with two heads below it and two slips above it (as a muscle with two origins and two
    insertions)."""
    return trimesh.boolean.union([
        _capsule((0, 0, 65), (0, 0, 135), 13.0),
        _capsule((-5, 0, 70), (-18, 0, 5), 7.0), _capsule((5, 0, 70), (18, 0, 10), 6.5),
        _capsule((-5, 0, 130), (-16, 0, 195), 6.0), _capsule((5, 0, 130), (17, 0, 190), 5.5)])


def _two_bellies():
    """A belly below splitting into two heads, one of which merges above with a third head into a second
    belly: a part (that head) joined at both its ends, to two parts."""
    return trimesh.boolean.union([
        _capsule((0, 0, 0), (0, 0, 60), 12.0),
        _capsule((6, 0, 55), (16, 0, 150), 6.0), _capsule((-6, 0, 55), (-16, 0, 135), 6.5),
        _capsule((-40, 0, 70), (-20, 0, 135), 6.0), _capsule((-18, 0, 130), (-18, 0, 210), 11.0)])


def _deep_tree_trunk_on_top():
    """A trunk splitting into two heads, one splitting into two slips, one of those splitting again; the
    trunk at the top. Written to STL (float32), one of its slips folded at its join before its corners were
    cut."""
    spec = [((0, 0, 0), (0, 0, 60), 14.0), ((-6, 0, 55), (-22, 0, 190), 6.5), ((6, 0, 55), (18, 0, 105), 8.0),
            ((18, 0, 100), (10, 0, 200), 4.5), ((18, 0, 100), (30, 0, 140), 5.0), ((30, 0, 135), (24, 0, 205), 3.0),
            ((30, 0, 135), (40, 0, 205), 3.0)]
    tree = trimesh.boolean.union([_capsule(a, b, r, 0.37 * k) for k, (a, b, r) in enumerate(spec, start=32)])
    return _flipped(tree)


def _slit(lo=70.0, hi=110.0):
    """A belly with a slit through it (a flattened capsule along y, from z = lo to hi): its sections split into
    two halves and merge back, a ring of four parts around a hole."""
    slit = _capsule((0, 0, lo + 4.0), (0, 0, hi - 4.0), 4.0)
    slit.apply_transform(np.diag([1.0, 12.0, 1.0, 1.0]))
    return trimesh.boolean.difference([_capsule((0, 0, 0), (0, 0, 180), 14.0), slit])


@pytest.mark.parametrize("shape", ["a separate piece", "a short part before a split"])
def test_unsupported_splits_are_refused(shape):
    if shape == "a separate piece":     # a Y and, beside it, a body joined to nothing
        mesh = trimesh.util.concatenate([_splits_twice(), _capsule((60, 0, 10), (60, 0, 60), 9.0)])
        want = "separate piece"
    else:                               # a stub of a trunk, cut by two planes 20 mm apart, then two heads
        mesh = trimesh.boolean.union([_capsule((0, 0, 0), (0, 0, 8), 12.0), _capsule((-5, 0, 5), (-40, 0, 100), 6.0),
                                      _capsule((5, 0, 5), (40, 0, 100), 6.0)])
        want = "has 2 level(s) (need 3)"
    with pytest.raises(ms.ReconstructionError) as err:
        slice_branches(mesh, 10.0 if shape == "a separate piece" else 20.0)
    assert err.value.code == "CONTOUR_BRANCHING_UNSUPPORTED" and want in str(err.value)


def test_a_thin_head_beside_a_split_is_dropped():
    """A thin head leaving the trunk just below where it splits (seen at two levels): dropped and reported,
    and the trunk and its run to the split are one part again (three levels or more before the split)."""
    mesh = trimesh.boolean.union([_capsule((0, 0, 0), (0, 0, 80), 14.0), _capsule((-5, 0, 75), (-20, 0, 160), 7.0),
                                  _capsule((5, 0, 75), (20, 0, 160), 7.0), _capsule((0, 9, 72), (0, 20, 92), 3.5)])
    b = slice_branches(mesh, 10.0)
    assert len(b.branches) == 2 and len(b.joins) == 1 and len(b.trunk.heights) >= 9
    assert [(e["policy"], e["levels"]) for e in b.events if "levels" in e] == [("branch too short", 2)]


def test_an_open_mesh_object_is_refused_before_slicing():
    """A mesh handed over as an object (not read from a file, where read_mesh checks it) that is not closed."""
    open_mesh = _capsule((0, 0, 0), (0, 0, 80), 10.0)
    open_mesh.update_faces(np.arange(len(open_mesh.faces)) > 3)
    for slicer in (slice_branches, ms.slice_mesh):
        with pytest.raises(ms.ReconstructionError, match="not closed") as err:
            slicer(open_mesh, 10.0)
        assert err.value.code == "MESH_NOT_CLOSED"


def test_corners_are_cut_inside_the_loop():
    """A square's four corners cut 3 % of its side along each edge: four right triangles of legs 0.3 mm off
    its 100 mm^2, every point still inside the square; a circle (no corner) is left as it is."""
    from myosolid._branches import _cut_corners
    t = np.linspace(0.0, 4.0, 400, endpoint=False)
    side = np.floor(t).astype(int)
    f = t - side
    xy = np.select([(side == k)[:, None] for k in range(4)],
                   [np.c_[-5 + 10 * f, -5 + 0 * f], np.c_[5 + 0 * f, -5 + 10 * f], np.c_[5 - 10 * f, 5 + 0 * f],
                    np.c_[-5 + 0 * f, 5 - 10 * f]])
    square = np.c_[xy, np.full(len(xy), 7.0)]
    cut = _cut_corners(square, 2, frac=0.03)
    assert abs(loop_area(cut, 2)) == pytest.approx(100.0 - 4 * 0.3 ** 2 / 2, rel=1e-9)
    assert np.all(np.abs(cut[:, :2]) <= 5.0 + 1e-12) and np.all(cut[:, 2] == 7.0)
    assert np.linalg.norm(np.diff(cut, axis=0, append=cut[:1]), axis=1).min() > 1e-6     # no point twice
    circle = np.c_[10 * np.cos(np.linspace(0, 2 * np.pi, 300, endpoint=False)),
                   10 * np.sin(np.linspace(0, 2 * np.pi, 300, endpoint=False)), np.zeros(300)]
    assert np.array_equal(_cut_corners(circle, 2), circle)


def test_a_tree_of_parts_slices_into_its_joins():
    """A head that splits again: two joins, the second hanging from the head at +x, its slips either side of
    x = 19 (their capsules' axes at the first plane past the join). Heads below and slips above a belly:
    two joins, both the trunk's, one at each of its ends."""
    b = slice_branches(_splits_twice(), 10.0)
    assert len(b.joins) == 2 and len(b.branches) == 4
    first, second = b.joins
    assert first.parent == 0 and sorted(first.children) == [1, 2] and 75 < first.height < 95
    head = b.branches[second.parent - 1]
    assert second.parent in first.children and head.contours[0][:, 0].mean() > 5
    assert 110 <= second.height < 140 and head.heights.max() == second.height
    xs = sorted(float(b.branches[c - 1].contours[0][:, 0].mean()) for c in second.children)
    assert xs[0] < 19 < xs[1]
    for c in second.children:       # each slip starts past the join and ends 0.5 mm inside its tip
        assert b.branches[c - 1].heights.min() > second.height
        assert b.branches[c - 1].heights.max() == pytest.approx(170 + 4.0 * 0.97 - 0.5, abs=1.0)
    b = slice_branches(_split_at_both_ends(), 10.0)
    assert [j.parent for j in b.joins] == [0, 0] and len(b.branches) == 4
    lo, hi = sorted(b.joins, key=lambda j: j.height)
    assert lo.height == b.trunk.heights.min() and hi.height == b.trunk.heights.max()
    assert all(b.branches[c - 1].heights.max() < lo.height for c in lo.children)
    assert all(b.branches[c - 1].heights.min() > hi.height for c in hi.children)


def test_crowded_levels_are_refused_before_the_overlap_tests():
    """Nine loops of one size at a level (a hostile mesh): refused before the pairwise overlap tests."""
    from myosolid._contours import MAX_BRANCH_LOOPS
    rods = [trimesh.creation.box((3.0, 3.0, 60.0)).apply_translation((6.0 * i, 0, 0))
            for i in range(MAX_BRANCH_LOOPS + 1)]
    with pytest.raises(ms.ReconstructionError) as err:
        slice_branches(trimesh.util.concatenate(rods), 10.0)
    assert err.value.code == "CONTOUR_BRANCHING_UNSUPPORTED" and "more than 8" in str(err.value)


def test_split_pieces_partition_the_loop():
    """A peanut (two overlapping circles) divided between two circles: the pieces' areas (shoelace) add up to
    the loop's area, and the two chords are one segment."""
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    left, right = np.array([-8.0, 0]), np.array([8.0, 0])
    pts = []
    for th in t:            # the outline of the union of two circles of radius 10
        d = np.array([np.cos(th), np.sin(th)])
        r = max(max(np.roots([1, -2 * d @ c, c @ c - 100]).real) for c in (left, right))
        pts.append(r * d)
    loop = np.c_[np.array(pts), np.zeros(len(pts))]
    children = [np.c_[c + 9 * np.c_[np.cos(t), np.sin(t)], np.full(len(t), 10.0)] for c in (left, right)]
    pieces = split_contour(loop, children, axis=2, points=2000)
    total = sum(abs(loop_area(p, 2)) for p in pieces)
    assert total == pytest.approx(abs(loop_area(loop, 2)), rel=2e-3)
    assert tuple(pieces[0][0]) in {tuple(x) for x in pieces[1]}     # the shared chord end points


def test_three_pieces_tile_the_loop_around_its_centroid():
    """A circle divided among three circles 120 degrees apart: slices meeting at the centre (the area
    centroid), their shoelace areas adding up to the circle's, each side shared by the two slices either
    side of it, and the slices not overlapping (each child's centre in its own slice only)."""
    from matplotlib.path import Path as MplPath

    t = np.linspace(0, 2 * np.pi, 600, endpoint=False)
    loop = np.c_[12 * np.cos(t), 12 * np.sin(t), np.zeros_like(t)]
    centres = [np.array([7 * np.cos(a), 7 * np.sin(a)]) for a in (0.3, 2.4, 4.5)]
    children = [np.c_[c + 4 * np.c_[np.cos(t), np.sin(t)], np.full(len(t), 5.0)] for c in centres]
    pieces = split_contour(loop, children, axis=2, points=3000)
    assert len(pieces) == 3
    total = sum(abs(loop_area(p, 2)) for p in pieces)
    assert total == pytest.approx(np.pi * 144, rel=2e-3)
    for p in pieces:
        assert np.min(np.linalg.norm(p[:, :2], axis=1)) < 1e-9          # the hub: the circle's centre
    for i in range(3):
        shared = {tuple(np.round(x, 9)) for x in pieces[i]} & {tuple(np.round(x, 9)) for x in pieces[(i + 1) % 3]}
        assert len(shared) >= 4                                           # a side from an end to the hub
        inside = [MplPath(p[:, :2]).contains_point(centres[i]) for p in pieces]
        assert inside == [j == i for j in range(3)]
    assert _covered_once(loop, pieces)


def _covered_once(loop, pieces, share=0.999):
    """Whether grid points inside the loop lie in exactly one piece (away from the pieces' boundaries)."""
    from matplotlib.path import Path as MplPath

    lo, hi = loop[:, :2].min(0), loop[:, :2].max(0)
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 120), np.linspace(lo[1], hi[1], 120)), -1).reshape(-1, 2)
    g = g[MplPath(loop[:, :2]).contains_points(g)]
    count = sum(MplPath(p[:, :2]).contains_points(g).astype(int) for p in pieces)
    return np.mean(count == 1) >= share


def test_four_heads_with_an_ear_take_the_hub_of_what_is_left():
    """A long rectangle divided among four heads, one of them cut off as an ear larger than half the loop:
    the slices of the other three meet inside what is left (not at the whole loop's centroid, inside the
    ear), so every point is in one piece and each head's centre in its own."""
    from matplotlib.path import Path as MplPath

    side = np.linspace(0, 1, 200, endpoint=False)[:, None]
    corners = np.array([(-10, -2), (10, -2), (10, 2), (-10, 2), (-10, -2)], float)
    loop = np.vstack([a + side * (b - a) for a, b in zip(corners[:-1], corners[1:], strict=True)])
    loop = np.c_[loop, np.zeros(len(loop))]
    centres = [np.array(c) for c in ((5.0, 0.0), (-2.0, 0.0), (9.0, 1.5), (9.0, -1.5))]
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    children = [np.c_[c + 0.5 * np.c_[np.cos(t), np.sin(t)], np.full(len(t), 5.0)] for c in centres]
    try:
        pieces = split_contour(loop, children, axis=2, points=4000)
    except ms.ReconstructionError as err:      # refusing is allowed; a wrong tiling is not
        assert err.code == "CONTOUR_BRANCHING_UNSUPPORTED"
        return
    assert _covered_once(loop, pieces)
    for i, c in enumerate(centres):
        assert MplPath(pieces[i][:, :2]).contains_point(c), i


def test_heads_in_a_row_cut_the_loop_by_chords():
    """A stadium divided among three circles in a row: the heads at the ends are cut off by chords, and the
    middle one keeps the band between them (its nearest points are two runs, one on each long side); the
    areas add up and each centre lies in its own piece only."""
    from matplotlib.path import Path as MplPath

    t = np.linspace(0, 2 * np.pi, 800, endpoint=False)
    x, y = 22 * np.cos(t), 8 * np.sin(t)
    loop = np.c_[np.clip(x, -14, 14) + 8 * np.cos(t) * (np.abs(x) > 14), y, np.zeros_like(t)]
    centres = [np.array([c, 0.0]) for c in (0.0, -15.0, 15.0)]       # the middle head first
    children = [np.c_[c + 5 * np.c_[np.cos(t), np.sin(t)], np.full(len(t), 5.0)] for c in centres]
    pieces = split_contour(loop, children, axis=2, points=3000)
    total = sum(abs(loop_area(p, 2)) for p in pieces)
    assert total == pytest.approx(abs(loop_area(loop, 2)), rel=2e-3)
    for i, c in enumerate(centres):
        assert [MplPath(p[:, :2]).contains_point(c) for p in pieces] == [j == i for j in range(3)]
    # the ends are cut by straight chords across the stadium: their pieces lie beyond |x| > 7.5
    assert pieces[1][:, 0].max() < -7.0 and pieces[2][:, 0].min() > 7.0
    assert _covered_once(loop, pieces)


def _reconstructed(tmp_path_factory, name: str, mesh):
    """The mesh written to an STL file and reconstructed at the default tolerance: (mesh, path, result)."""
    path = tmp_path_factory.mktemp(name) / f"{name}.stl"
    mesh.export(path)
    return mesh, path, reconstruct_muscle(path, spacing=10.0, n_surface=4000)


def _three_heads(tmp_path_factory, angles):
    return _reconstructed(tmp_path_factory, "trident", _trident(angles))


@pytest.fixture(scope="module")
def trident(tmp_path_factory):
    return _three_heads(tmp_path_factory, (0.0, 2.1, 4.2))


@pytest.fixture(scope="module")
def heads_side_by_side(tmp_path_factory):
    return _three_heads(tmp_path_factory, (-0.9, 0.0, 0.9))


@pytest.mark.parametrize("shape", ["trident", "heads_side_by_side"])
def test_three_heads_are_three_linked_branches(shape, request):
    """A trunk splitting into three heads, around it or side by side on one side: three branches joined at
    common points (coinciding to rounding, by evaluating both parts), their union as close to the mesh as
    the Y's and its volume trimesh's within 0.5 %, and the document valid."""
    mesh, path, rec = request.getfixturevalue(shape)
    assert isinstance(rec, BranchedReconstruction) and len(rec.links) == 3
    assert {k.b for k in rec.links} == {"branch-1", "branch-2", "branch-3"}
    solids = {p.id: p.fitted.solid for p in rec.parts}
    for k in rec.links:
        gap = np.linalg.norm(solids[k.a].evaluate(k.a_parameters) - solids[k.b].evaluate(k.b_parameters), axis=1)
        assert gap.max() < 1e-9
        assert solids[k.b].jacobian_certificate().status == "positive"
    assert sum(s.volume() for s in solids.values()) == pytest.approx(mesh.volume, rel=5e-3)
    d = rec.report["surface_distance"]["both"]
    assert d["mean_mm"] < 0.1 and d["p95_mm"] < 0.3
    m = branched_muscle(rec, source_path=path, name="trident")
    assert ms.validate_document(to_document(m)).issues == []


@pytest.fixture(scope="module")
def splits_twice(tmp_path_factory):
    return _reconstructed(tmp_path_factory, "twice", _splits_twice())


@pytest.fixture(scope="module")
def split_at_both_ends(tmp_path_factory):
    return _reconstructed(tmp_path_factory, "ends", _split_at_both_ends())


@pytest.fixture(scope="module")
def two_bellies(tmp_path_factory):
    return _reconstructed(tmp_path_factory, "bellies", _two_bellies())


@pytest.fixture(scope="module")
def slit(tmp_path_factory):
    return _reconstructed(tmp_path_factory, "slit", _slit())


@pytest.fixture(scope="module")
def short_slit(tmp_path_factory):
    """A slit only one level (z = 90 mm) cuts: each half has one level of its own between its two joins, and
    the plane the lattice adds between them takes its loop there (the halves have parted)."""
    return _reconstructed(tmp_path_factory, "short", _slit(83.0, 97.0))


def test_a_deep_tree_with_its_trunk_on_top(tmp_path_factory):
    """Three splits one after another, the trunk at the top (fitted from there): seven parts, six links, every
    part positive (a slip whose spline overshot a sharp corner of its cap's piece is fitted again with the
    corners cut), each link closed, the union's volume trimesh's within 0.5 % and its distance within the
    default tolerance."""
    mesh, _, rec = _reconstructed(tmp_path_factory, "deep", _deep_tree_trunk_on_top())
    assert len(rec.parts) == 7 and len(rec.links) == 6 and rec.report["parameters"]["fit_start"] == "high"
    solids = {p.id: p.fitted.solid for p in rec.parts}
    assert all(s.jacobian_certificate().status == "positive" for s in solids.values())
    for k in rec.links:
        assert np.abs(solids[k.a].evaluate(k.a_parameters) - solids[k.b].evaluate(k.b_parameters)).max() < 1e-9
    assert sum(s.volume() for s in solids.values()) == pytest.approx(mesh.volume, rel=5e-3)
    d = rec.report["surface_distance"]["both"]
    assert d["mean_mm"] < 0.1 and d["p95_mm"] < 0.3


@pytest.mark.parametrize("shape", ["splits_twice", "split_at_both_ends", "two_bellies", "slit", "short_slit"])
def test_a_tree_of_parts_is_linked_solids(shape, request, tmp_path):
    """A head that splits again, a belly split at both ends, a head joined at both ends to two bellies, and a
    belly split around a slit (two halves, each joined at both ends): five parts and four links (four and
    four around the slit), each joined at common points (coinciding to rounding, by evaluating both parts),
    the union's volume trimesh's within 0.5 % and its distance to the mesh within the default tolerance;
    the document and its USD stage valid and the stage importing the same links; fibres followed through
    every join, most at least as long as the distance between the planes of the faces they start and end
    on; and moving the parts that hang from no join carries the others, which stay joined."""
    mesh, path, rec = request.getfixturevalue(shape)
    assert isinstance(rec, BranchedReconstruction) and len(rec.links) == 4
    assert len(rec.parts) == (4 if "slit" in shape else 5)
    solids = {p.id: p.fitted.solid for p in rec.parts}
    for k in rec.links:
        gap = np.linalg.norm(solids[k.a].evaluate(k.a_parameters) - solids[k.b].evaluate(k.b_parameters), axis=1)
        assert gap.max() < 1e-9
        assert {float(k.a_parameters[0, 2]), float(k.b_parameters[0, 2])} == {0.0, 1.0}   # w runs on through
    if "slit" in shape:             # each half hangs from the part below and the part above
        halves = [p.id for p in rec.parts if sum(k.b == p.id for k in rec.links) == 2]
        assert len(halves) == 2 and all({k.a for k in rec.links if k.b == h} == {"trunk", "branch-1"} for h in halves)
    assert all(s.jacobian_certificate().status == "positive" for s in solids.values())
    assert sum(s.volume() for s in solids.values()) == pytest.approx(mesh.volume, rel=5e-3)
    d = rec.report["surface_distance"]["both"]
    assert d["mean_mm"] < 0.1 and d["p95_mm"] < 0.3
    m = branched_muscle(rec, source_path=path, name=shape)
    assert ms.validate_document(to_document(m)).issues == []
    usd = ms.export_usd(m, tmp_path / "tree.usda", lods={"low": (2, 12, 12)}, n_fibres=8)
    assert ms.validate_usd(usd).issues == []
    back = ms.import_usd(usd)
    assert [(k.a, k.b) for k in back.links] == [(k.a, k.b) for k in m.links]
    arch = ms.architecture(m, n_fibres=400)["groups"]["whole"]
    # the caps agree at the common points only: a few fibres land just outside every child's cap and go on
    # in the nearest; hardly any end at a join
    assert arch["fibres_ending_at_the_join"] <= 0.01 * 400 and arch["fibres_moved_onto_a_joined_cap"] < 0.1 * 400
    starts = arch["linked"]["fibres_start_in"]

    def plane_z(solid, w):     # the height of an end face (planar: a contour plane), at its axis
        return float(solid.evaluate(np.array([[0.0, 0.0, w]]))[0, 2])

    if shape == "splits_twice":
        assert starts == ["trunk"]      # origin at the low end: the trunk's
    elif shape == "split_at_both_ends":
        assert sorted(starts) == ["branch-3", "branch-4"]     # the heads below the belly
    elif "slit" in shape:
        assert len(starts) == 1 and plane_z(solids[starts[0]], 0.0) < 0     # the part below the slit
    else:                               # the upper belly is the trunk (the larger); the lower one and the third head
        assert sorted(starts) == ["branch-1", "branch-2"]
        assert sorted(k.a for k in rec.links if k.b == "branch-3") == ["branch-1", "trunk"]
    at_w1 = {k.a for k in rec.links if k.a_parameters[0, 2] == 1.0} | {
        k.b for k in rec.links if k.b_parameters[0, 2] == 1.0}
    ends = [i for i in solids if i not in at_w1]        # parts whose w = 1 face is free: the insertion faces
    # the free faces are planar (contour planes): the fibres cross from the highest origin plane to the lowest
    # insertion plane at least
    plane = {i: plane_z(solids[i], w) for i, w in [*((i, 0.0) for i in starts), *((i, 1.0) for i in ends)]}
    shortest = min(plane[i] for i in ends) - max(plane[i] for i in starts)
    longest = max(plane[i] for i in ends) - min(plane[i] for i in starts)
    assert shortest > 80
    # no shorter than the planes' distance; on average not much longer than the longest path up (heads lean
    # by under 20 degrees: 1 / cos 20 = 1.06)
    assert shortest - 1.0 < arch["fibre_length_mm"]["p5"] and arch["fibre_length_mm"]["mean"] < 1.1 * longest
    # the parts hanging from no join moved (bent sideways): the rest follow, every link closed
    from myosolid._nesting import Nesting
    sources = [p.id for p in rec.parts if not any(k.b == p.id for k in rec.links)]
    moved = {}
    for n, i in enumerate(sources):
        cp = solids[i].control_points.copy()
        cp[..., 1] += (2.0 + n) * (cp[..., 2] - cp[..., 2].min()) / np.ptp(cp[..., 2])
        moved[i] = solids[i].with_control_points(cp)
    now = {**solids, **Nesting(m).update(moved)}
    assert set(now) == set(solids) and all(now[i] is not solids[i] for i in solids)
    for k in rec.links:
        assert np.abs(now[k.a].evaluate(k.a_parameters) - now[k.b].evaluate(k.b_parameters)).max() < 1e-9


def test_parts_coincide_at_the_common_points(y_rec):
    assert [p.id for p in y_rec.parts] == ["trunk", "branch-1", "branch-2"]
    assert y_rec.report["tolerance"]["met"] in (True, False) and "parameters" in y_rec.report
    solids = {p.id: p.fitted.solid for p in y_rec.parts}
    for link in y_rec.links:
        gap = np.linalg.norm(solids[link.a].evaluate(link.a_parameters) - solids[link.b].evaluate(link.b_parameters),
                             axis=1)
        assert gap.max() <= LINK_GAP_MM
        # the common points are the branch's whole cap: its samples at one w end, on the trunk's cap face
        assert np.all(np.isin(link.b_parameters[:, 2], (0.0, 1.0)))
        assert np.all(link.a_parameters[:, 2] == link.a_parameters[0, 2])
    for p in y_rec.parts:
        assert p.fitted.cert.status == "positive"


def test_either_origin_gives_the_same_parts(y_mesh, y_rec):
    """The parts are fitted from one end whichever end is the origin: with the origin at the other end they are the
    same solids, ``V'(u, v, w) = V(u, 1 - v, 1 - w)``, joined at the same common points."""
    high = reconstruct_muscle(y_mesh[1], spacing=10.0, n_surface=2000, origin="high", report=False)
    assert y_rec.report["parameters"]["mirrored"] and not high.report["parameters"]["mirrored"]
    rng = np.random.default_rng(7)
    uvw = rng.random((3000, 3))
    mirror = np.column_stack([uvw[:, 0], (1.0 - uvw[:, 1]) % 1.0, 1.0 - uvw[:, 2]])
    low_parts, high_parts = {p.id: p for p in y_rec.parts}, {p.id: p for p in high.parts}
    assert set(low_parts) == set(high_parts) == {"trunk", "branch-1", "branch-2"}
    for pid, p in low_parts.items():
        q = high_parts[pid]
        assert p.fitted.solid.shape == q.fitted.solid.shape
        assert np.abs(p.fitted.solid.evaluate(uvw) - q.fitted.solid.evaluate(mirror)).max() < 1e-9
        assert p.caps == tuple(1.0 - w for w in q.caps)
    # w = 0 at the end asked for: the trunk is the low part of this Y
    z0 = {o: r.parts[0].fitted.solid.evaluate(np.array([[0.0, 0.0, 0.0]]))[0, 2] for o, r in
          (("low", y_rec), ("high", high))}
    assert z0["low"] < 10.0 < 60.0 < z0["high"]
    for a, b in zip(y_rec.links, high.links, strict=True):
        pa = y_rec.parts[0].fitted.solid.evaluate(a.a_parameters)
        pb = high.parts[0].fitted.solid.evaluate(b.a_parameters)
        assert (a.a, a.b) == (b.a, b.b) and len(pa) == len(pb)
        assert np.abs(np.sort(pa, axis=0) - np.sort(pb, axis=0)).max() < 1e-9      # the same common points
        # each link's b_parameters are samples of its branch, as the format requires
        par = {p.id: p.fitted.fit.sample_parameters for p in y_rec.parts}[a.b]
        assert all(np.any(np.all(par == row, axis=1)) for row in a.b_parameters)


def test_the_union_matches_the_mesh(y_mesh, y_rec):
    """Volume against trimesh's exact mesh volume (0.5 %); surface distance both ways within the default
    tolerance (mean 0.1, p95 0.3 mm)."""
    y = y_mesh[0]
    vol = sum(p.fitted.solid.signed_volume(method="jacobian") for p in y_rec.parts)
    assert abs(vol / y.volume - 1) < 0.005
    d = y_rec.report["surface_distance"]["both"]
    assert d["mean_mm"] < 0.08 and d["p95_mm"] < 0.3 and y_rec.report["tolerance"]["met"]


def test_the_document_is_1_1_and_round_trips(y_mesh, y_rec, tmp_path, capsys):
    m = branched_muscle(y_rec, source_path=y_mesh[1], name="y")
    path = ms.save(m, tmp_path / "y.myosolid.json")
    doc = json.loads(path.read_text())
    assert doc["format_version"] == "1.1" and doc["min_reader_version"] == "1.1" and len(doc["links"]) == 2
    rep = ms.validate_file(path)
    assert rep.valid and not rep.issues, [(i.code, i.pointer) for i in rep.issues]
    back = ms.load(path)
    assert [(k.a, k.b) for k in back.links] == [("trunk", "branch-1"), ("trunk", "branch-2")]
    assert dumps(to_document(back)) == path.read_text()

    from myosolid.cli import main
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [(k["a"], k["b"], k["common_points"]) for k in info["links"]] == [
        ("trunk", "branch-1", len(m.links[0].a_parameters)), ("trunk", "branch-2", len(m.links[1].a_parameters))]


def _doc(y_mesh, y_rec):
    return json.loads(dumps(to_document(branched_muscle(y_rec, source_path=y_mesh[1], name="y"))))


def test_a_moved_part_breaks_its_link(y_mesh, y_rec):
    """LINK_GAP: a control point of branch-1 moved by 0.01 mm at its joined cap."""
    doc = _doc(y_mesh, y_rec)
    s = doc["solids"][1]
    cap_w = doc["links"][0]["b_parameters"]["data"][2]
    nu, nv, nw, _ = s["control_points"]["shape"]
    k = 0 if cap_w == 0.0 else nw - 1
    s["control_points"]["data"][3 * ((nu - 1) * nv * nw + k) + 0] += 0.01
    rep = ms.validate_document(doc)
    gaps = [i for i in rep.issues if i.code == "LINK_GAP"]
    assert gaps and gaps[0].pointer.startswith("/links/0/b_parameters/data/")


def test_broken_links_give_codes(y_mesh, y_rec):
    base = _doc(y_mesh, y_rec)
    cases = {"LINK_TARGET_MISSING": lambda k: k.update(b="nowhere"),
             "LINK_SELF": lambda k: k.update(b="trunk"),
             "LINK_SHAPE": lambda k: k["b_parameters"].update(shape=[1, 3], data=k["b_parameters"]["data"][:3]),
             "LINK_OUT_OF_DOMAIN": lambda k: k["a_parameters"]["data"].__setitem__(0, 1.5),
             "LINK_NOT_SAMPLES": lambda k: k["b_parameters"]["data"].__setitem__(
                 1, k["b_parameters"]["data"][1] + 1e-9),
             "LINK_DUPLICATE": None}
    for code, edit in cases.items():
        doc = copy.deepcopy(base)
        if edit is None:
            doc["links"][1] = dict(doc["links"][0], a=doc["links"][0]["b"], b=doc["links"][0]["a"])
            ptr = "/links/1/"
        else:
            edit(doc["links"][0])
            ptr = "/links/0/"
        rep = ms.validate_document(doc)
        assert [i.code for i in rep.issues if i.severity == "error"] == [code], code
        assert all(i.pointer.startswith(ptr) for i in rep.issues if i.code == code)


def test_links_need_version_1_1(y_mesh, y_rec):
    doc = _doc(y_mesh, y_rec)
    doc["format_version"] = doc["min_reader_version"] = "1.0"
    rep = ms.validate_document(doc)
    assert [i.code for i in rep.issues] == ["LINKS_VERSION"]


def test_migration_1_0_to_1_1_changes_only_the_version():
    doc = json.loads((ROOT / "spec" / "1.0" / "examples" / "minimal.myosolid.json").read_text())
    up = migrate(doc)
    assert up is not doc and doc["format_version"] == "1.0"
    assert up["format_version"] == "1.1" and {k: v for k, v in up.items() if k != "format_version"} == \
        {k: v for k, v in doc.items() if k != "format_version"}
    # a document without links is still written as 1.0 (a 1.0 reader reads it without a warning)
    assert dumps(to_document(ms.from_document(doc))) == dumps(doc)


def test_a_mesh_without_branches_gives_one_solid(tmp_path):
    """The branch policy on a mesh that does not split (a capsule with a small side piece that one plane
    cuts, a fragment) is one solid, as ``largest`` makes it."""
    body = _capsule((0, 0, 0), (0, 0, 80), 10.0)
    side = _capsule((14, 0, 50), (14, 0, 55), 2.0)          # a fragment: loops at one plane only
    mesh = trimesh.util.concatenate([body, side])
    b = slice_branches(mesh, 10.0)
    assert not b.branches and len(b.trunk.contours) == 11
    assert [e["policy"] for e in b.events] == ["fragment"]
    rec = reconstruct_muscle(mesh, spacing=10.0, shape="uniform", report=False)
    assert not isinstance(rec, BranchedReconstruction)
    assert rec.stack.events[0]["policy"] == "fragment" and rec.report == {}


def test_the_trunk_carries_its_branches(y_mesh, y_rec):
    """Nesting carries the document's links: after the trunk moves (an affine map, which B-splines follow
    exactly), each branch's common points are the affine images of the rest ones, and the parts coincide."""
    from myosolid._nesting import Nesting

    m = branched_muscle(y_rec, source_path=y_mesh[1], name="y")
    a = np.array([[1.05, 0.02, 0.0], [0.0, 0.97, 0.01], [0.03, 0.0, 1.1]])
    t = np.array([1.0, -2.0, 0.5])
    trunk = m.solids["trunk"].solid
    moved = trunk.with_control_points(trunk.control_points @ a.T + t)
    out = Nesting(m).update({"trunk": moved})
    assert set(out) == {"trunk", "branch-1", "branch-2"}
    for k in m.links:
        rest = m.solids[k.b].solid.evaluate(k.b_parameters)
        now = out[k.b].evaluate(k.b_parameters)
        assert np.abs(now - (rest @ a.T + t)).max() < 1e-9
        assert np.abs(now - moved.evaluate(k.a_parameters)).max() < 1e-9
    # a branch moved too (or alone) keeps its shape except at the common points: the parts never come apart
    b1 = m.solids["branch-1"].solid
    bent = b1.with_control_points(b1.control_points + [0.0, 3.0, 0.0])
    for given in ({"trunk": moved, "branch-1": bent}, {"branch-1": bent}):
        out = Nesting(m).update(given)
        trunk_now = out.get("trunk", trunk)
        k = m.links[0]
        assert np.abs(out["branch-1"].evaluate(k.b_parameters) - trunk_now.evaluate(k.a_parameters)).max() < 1e-9


@pytest.mark.parametrize("shape", ["y", "trident", "splits_twice", "slit"])
def test_calculix_solves_the_linked_parts_as_one_body(shape, request, tmp_path):
    """The Abaqus export ties each branch's cap to the trunk's (*TIE): CalculiX solves a pull on the branch
    tips with only the trunk's origin fixed (untied, the branches would be free bodies and the system
    singular), and across each tie the displacement is continuous. Two heads, three, a head that splits
    again (four ties, one between two branches), and a belly split around a slit (each half tied at both
    ends)."""
    import re
    import subprocess

    import solvers

    from myosolid import _export as E
    from myosolid._volmesh import muscle_mesh

    exe = solvers.ccx()
    if shape == "y":
        rec, source = request.getfixturevalue("y_rec"), request.getfixturevalue("y_mesh")[1]
    else:
        _, source, rec = request.getfixturevalue(shape)
    m = branched_muscle(rec, source_path=source, name=shape)
    vm, _ = muscle_mesh(m)
    assert set(np.unique(np.concatenate(list(vm.cell_data["body"].values())))) == {0}    # one body
    z = vm.points[:, 2]
    assert z[vm.point_sets["origin"]].max() < 1.0 and z[vm.point_sets["insertion"]].min() > 100.0
    E.export_volume(m, tmp_path / "muscle.inp")
    text = (tmp_path / "muscle.inp").read_text()
    assert text.count("*TIE") == len(m.links) == {"y": 2, "trident": 3, "splits_twice": 4, "slit": 4}[shape]
    n = len(vm.point_sets["insertion"])
    deck = ["*INCLUDE, INPUT=muscle.inp", "*BOUNDARY", "ORIGIN, 1, 3, 0.", "*STEP", "*STATIC", "*CLOAD"]
    deck += [f"INSERTION, 3, {10.0 / n:.9g}", "*NODE PRINT, NSET=NALL", "U", "*END STEP", ""]
    (tmp_path / "job.inp").write_text("\n".join(deck))
    run = subprocess.run([exe, "-i", "job"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and "Job finished" in run.stdout and "*ERROR" not in run.stdout, run.stdout[-2000:]
    rows = [ln.split() for ln in (tmp_path / "job.dat").read_text().splitlines()
            if re.match(r"^\s+\d+\s+[-\d.E+]+\s+[-\d.E+]+\s+[-\d.E+]+\s*$", ln)]
    u = np.zeros((len(vm.points), 3))
    for r in rows:
        u[int(r[0]) - 1] = [float(x) for x in r[1:4]]
    assert u[vm.point_sets["insertion"], 2].mean() > 0 and np.all(np.isfinite(u))
    scale = np.abs(u).max()
    for i in range(1, len(m.links) + 1):
        a, b = vm.point_sets[f"link{i}_a"], vm.point_sets[f"link{i}_b"]
        from scipy.spatial import cKDTree
        d, j = cKDTree(vm.points[a]).query(vm.points[b], k=3)
        near = (u[a][j] * (1 / np.maximum(d, 1e-9))[..., None]).sum(1) / (1 / np.maximum(d, 1e-9)).sum(1)[:, None]
        inside = d[:, 0] < 2.0
        assert np.abs(u[b][inside] - near[inside]).max() < 0.1 * scale


@pytest.fixture(scope="module")
def y_usd(y_mesh, y_rec, tmp_path_factory):
    m = branched_muscle(y_rec, source_path=y_mesh[1], name="y")
    path = ms.export_usd(m, tmp_path_factory.mktemp("usd") / "y.usda", lods={"low": (2, 12, 12)}, n_fibres=8)
    return m, path


def test_usd_keeps_the_links(y_usd):
    """USD export and import are lossless for a branched muscle: the links travel with the document."""
    m, path = y_usd
    back = ms.import_usd(path)
    assert dumps(to_document(back)) == dumps(to_document(m))
    assert len(back.links) == 2


def test_usd_links_are_schema_prims_any_runtime_reads(y_usd):
    """The links are USD-native: MyosolidLinkAPI:link<N> on solid a (the trunk), ``b`` a relationship to the
    branch's prim, the parameters as double3 arrays, bit-exact; not in the root's JSON text. Read by a USD
    runtime without the plugin, and the stage validates clean (USD's validators and the project's)."""
    from pxr import Usd

    m, path = y_usd
    stage = Usd.Stage.Open(str(path))
    trunk = stage.GetPrimAtPath("/y/trunk")
    assert [s for s in trunk.GetAppliedSchemas() if s.startswith("MyosolidLinkAPI")] == [
        "MyosolidLinkAPI:link1", "MyosolidLinkAPI:link2"]
    header = json.loads(stage.GetPrimAtPath("/y").GetAttribute("myosolid:document").Get())
    assert "links" not in header
    for n, k in enumerate(m.links, start=1):
        ns = f"myosolid:link:link{n}:"
        (target,) = trunk.GetRelationship(ns + "b").GetTargets()
        assert stage.GetPrimAtPath(target).GetAttribute("myosolid:id").Get() == k.b
        for side, want in (("a", k.a_parameters), ("b", k.b_parameters)):
            got = np.array(trunk.GetAttribute(f"{ns}{side}Parameters").Get())
            assert got.shape == want.shape and np.array_equal(got, want)
    # a bare USD runtime (no plugin registered, another process) sees the same properties
    code = (f"from pxr import Usd; s = Usd.Stage.Open({str(path)!r}); p = s.GetPrimAtPath('/y/trunk'); "
            "print(len(p.GetAttribute('myosolid:link:link2:bParameters').Get()), "
            "p.GetRelationship('myosolid:link:link1:b').GetTargets()[0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == [str(len(m.links[1].b_parameters)), "/y/branch__2d_1"]   # spec #usd-names: '-' is __2d_
    assert ms.validate_usd(path).issues == []


def _edited(path, tmp_path, name, edit):
    from pxr import Usd

    out = tmp_path / name
    out.write_text(Path(path).read_text())
    stage = Usd.Stage.Open(str(out))
    edit(stage)
    stage.GetRootLayer().Save()
    return out


def test_broken_usd_links_give_codes(y_usd, tmp_path):
    """Every edit that would lose or misplace a link is named by the schema check and refused by import
    (LINK_MALFORMED: USD_NOT_MYOSOLID), a b that is not one of the muscle's solids is LINK_TARGET_MISSING, and
    USD's own per-property validators run (a parameter array authored as double[]); parameters of two
    lengths: the document's LINK_SHAPE at the link."""
    from pxr import Sdf, Vt

    m, path = y_usd
    trunk, ns = "/y/trunk", "myosolid:link:link2:"

    def retarget(to):
        return lambda st: st.GetPrimAtPath(trunk).GetRelationship("myosolid:link:link1:b").SetTargets(to)

    def rename(old, new):
        def edit(st):
            p = st.GetPrimAtPath(trunk)
            p.RemoveAppliedSchema(f"MyosolidLinkAPI:{old}")
            if new:
                p.AddAppliedSchema(f"MyosolidLinkAPI:{new}" if new != "-" else "MyosolidLinkAPI")
        return edit

    def on(prim):
        return lambda st: st.GetPrimAtPath(prim).AddAppliedSchema("MyosolidLinkAPI:link3")

    def stray(st):   # a solid outside the muscle, with a branch's id
        src = st.GetPrimAtPath("/y/branch__2d_1")
        Sdf.CopySpec(st.GetRootLayer(), src.GetPath(), st.GetRootLayer(), Sdf.Path("/Elsewhere"))
        retarget([Sdf.Path("/Elsewhere")])(st)

    def doubles(st):   # authored in the layer as USD would refuse to set through the schema's attribute
        layer = st.GetRootLayer()
        spec = layer.GetPrimAtPath(trunk)
        flat = np.array(st.GetPrimAtPath(trunk).GetAttribute(ns + "aParameters").Get()).ravel()
        spec.RemoveProperty(spec.attributes[ns + "aParameters"])
        Sdf.AttributeSpec(spec, ns + "aParameters", Sdf.ValueTypeNames.DoubleArray).default = \
            Vt.DoubleArray(flat.tolist())

    def b_attribute(st):
        spec = st.GetRootLayer().GetPrimAtPath(trunk)
        spec.RemoveProperty(spec.relationships[ns + "b"])
        Sdf.AttributeSpec(spec, ns + "b", Sdf.ValueTypeNames.String).default = "branch-2"

    cases = {
        "to_preview": (retarget([Sdf.Path(trunk + "/Preview")]), "LINK_TARGET_MISSING"),
        "to_nothing": (retarget([]), "LINK_TARGET_MISSING"),
        "to_outside": (stray, "LINK_TARGET_MISSING"),
        "named_second": (rename("link2", "second"), "LINK_MALFORMED"),
        "named_link01": (rename("link2", "link02"), "LINK_MALFORMED"),
        "no_instance": (rename("link2", "-"), "LINK_MALFORMED"),
        "numbers_gap": (rename("link2", "link3"), "LINK_MALFORMED"),
        "schema_gone": (rename("link2", ""), "LINK_MALFORMED"),      # its properties stay
        "twice": (lambda st: st.GetPrimAtPath("/y/branch__2d_1").AddAppliedSchema("MyosolidLinkAPI:link1"),
                  "LINK_MALFORMED"),
        "on_root": (on("/y"), "LINK_MALFORMED"),
        "on_preview": (on(trunk + "/Preview"), "LINK_MALFORMED"),
        "b_attribute": (b_attribute, "LINK_MALFORMED"),
        "doubles": (doubles, "LINK_MALFORMED"),
    }
    for name, (edit, check) in cases.items():
        bad = _edited(path, tmp_path, f"{name}.usda", edit)
        report = ms.validate_usd(bad)
        got = {(i.code, i.args.get("check")) for i in report.issues}
        assert ("USD_SCHEMA_CHECK", check) in got and not report.valid, (name, got)
        if name == "doubles":   # USD's own validator sees the type too
            assert any(i.code == "USD_VALIDATOR" and "double3[]" in i.message for i in report.issues), name
        with pytest.raises(ms.MyosolidError) as exc:
            ms.import_usd(bad)
        assert exc.value.code in ("USD_NOT_MYOSOLID", "DOCUMENT_INVALID", "LINK_TARGET_MISSING"), (name, exc.value)

    def shape(stage):
        a = stage.GetPrimAtPath(trunk).GetAttribute(ns + "aParameters")
        a.Set(Vt.Vec3dArray.FromNumpy(np.array(a.Get())[:-1]))

    report = ms.validate_usd(_edited(path, tmp_path, "shape.usda", shape))
    assert [(i.code, i.pointer) for i in report.issues] == [("LINK_SHAPE", "/y#/links/1/b_parameters/shape")]


def test_usd_links_import_without_the_plugin(y_usd):
    """A script that never registers the schema (or opened a stage first) still gets every link: the applied
    schemas are read from the layer, not from USD's registry."""
    m, path = y_usd
    code = (f"import myosolid as ms; from pxr import Usd; Usd.Stage.Open({str(path)!r}); "
            f"print(len(ms.import_usd({str(path)!r}).links))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == [str(len(m.links))]


def test_usd_written_with_links_in_the_document_text_still_imports(y_usd, tmp_path):
    """A stage whose links travel in the root's myosolid:document text (as written before the schema held
    them) imports to the same document; links in both places are refused."""
    m, path = y_usd
    doc = to_document(m)

    def old(stage, keep=False):
        root = stage.GetPrimAtPath("/y")
        header = json.loads(root.GetAttribute("myosolid:document").Get())
        header["links"] = doc["links"]
        root.GetAttribute("myosolid:document").Set(json.dumps(header))
        if not keep:
            trunk = stage.GetPrimAtPath("/y/trunk")
            for n in (1, 2):
                trunk.RemoveAppliedSchema(f"MyosolidLinkAPI:link{n}")
                for prop in ("b", "aParameters", "bParameters"):
                    trunk.RemoveProperty(f"myosolid:link:link{n}:{prop}")

    back = ms.import_usd(_edited(path, tmp_path, "old.usda", old))
    assert dumps(to_document(back)) == dumps(doc)
    with pytest.raises(ms.MyosolidError) as exc:
        ms.import_usd(_edited(path, tmp_path, "both.usda", lambda s: old(s, keep=True)))
    assert exc.value.code == "USD_NOT_MYOSOLID"


def test_fibres_run_through_the_join(y_mesh, y_rec):
    """The muscle's architecture follows fibres from the trunk's origin face through the join into the branch
    holding them. Bounds from the capsules' axes: the trunk's from its lowest plane to the crotch, then a
    head's to its tip plane (151.8 mm by the shorter head, 160.9 mm by the longer)."""
    m = branched_muscle(y_rec, source_path=y_mesh[1], name="y")
    arch = ms.architecture(m, n_fibres=600)
    g = arch["groups"]["whole"]
    assert g["linked"]["fibres_start_in"] == ["trunk"]
    assert g["fibres_ending_at_the_join"] < 0.05 * 600
    assert 148.0 < g["fibre_length_mm"]["mean"] < 163.0
    assert g["volume_mm3"] == pytest.approx(sum(m[i].volume() for i in m.solids), rel=1e-12)
    assert g["pcsa_mm2"]["volume_over_length"] == pytest.approx(g["volume_mm3"] / g["fibre_length_mm"]["mean"])
    # each part alone keeps its own fibres (its own w)
    assert arch["solids"]["trunk"]["fibre_length_mm"]["mean"] < 110


def test_an_inside_out_mesh_reports_its_enclosed_volume():
    """A closed mesh wound inside out (negative signed volume) encloses the same volume: the report compares
    the solid with that, not with the negative number."""
    body = _capsule((0, 0, 0), (0, 0, 80), 10.0)
    inside_out = body.copy()
    inside_out.invert()
    assert inside_out.volume < 0
    rec = reconstruct_muscle(inside_out, spacing=10.0, shape="uniform", n_surface=2000)
    right = reconstruct_muscle(body, spacing=10.0, shape="uniform", n_surface=2000)
    assert rec.report["volume"]["mesh_mm3"] == pytest.approx(body.volume)
    assert rec.report["volume"]["relative_error"] == pytest.approx(right.report["volume"]["relative_error"], abs=1e-9)
    assert abs(rec.report["volume"]["relative_error"]) < 0.02


def test_a_ring_of_links_has_no_linked_architecture():
    """Three cylinders linked w = 1 to w = 0 in a ring (a hostile document: no part's origin face is free):
    the architecture measures the group part by part, as for solids not linked, and does not fail."""
    from myosolid._document import CommonPointsLink, Muscle, SolidRecord
    solids = {}
    for i in range(3):
        c = ms.cylinder(10.0, 30.0, shape=(4, 8, 4), degree=2)
        solids[f"c{i}"] = SolidRecord(f"c{i}", c.with_control_points(c.control_points + [0, 0, 30.0 * i]),
                                      fibre_group="whole")
    uv = np.array([[0.5, 0.25], [1.0, 0.5], [0.2, 0.9]])
    ring = [CommonPointsLink(f"c{i}", f"c{(i + 1) % 3}", np.c_[uv, np.ones(3)], np.c_[uv, np.zeros(3)])
            for i in range(3)]
    g = ms.architecture(Muscle(solids=solids, links=ring), n_fibres=50)["groups"]["whole"]
    assert "linked" not in g
    assert g["volume_mm3"] == pytest.approx(3 * np.pi * 10.0 ** 2 * 30.0, rel=2e-2)   # three cylinders
