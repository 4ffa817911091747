"""Writes the conformance corpus: valid documents and invalid ones with their expected reports.

Every invalid case is one deliberate mutation of a valid document, and its
expected report names, by hand, the codes and JSON Pointers the mutation must
produce. The test suite checks the committed files are what this script writes
(``python tests/conformance/generate.py --check``) and that the validator's
reports match the expectations.

All geometry here is synthetic (canonical shapes), and says so in its provenance.
"""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np

import myosolid as ms
from myosolid._document import dumps, from_document, to_document

HERE = Path(__file__).parent
PROVENANCE = {"method": "synthetic", "sources": [{"name": "myosolid canonical shapes", "kind": "synthetic"}],
              "license": "CC0-1.0", "attribution": "Myosolid conformance corpus (synthetic geometry)",
              "notes": "Synthetic test geometry; not anatomical data."}
FRAME = {"description": "synthetic: origin at the centre of the proximal cap, z along the muscle",
         "axes": {"x": "unknown", "y": "unknown", "z": "inferior"}, "handedness": "right"}
MUSCLE = {"name": "synthetic", "side": "none", "species": "none (synthetic)"}


def muscle_doc(solids, nesting=(), strict=True, links=()) -> dict:
    m = ms.Muscle(solids={r.id: r for r in solids}, muscle=dict(MUSCLE), frame=dict(FRAME),
                  provenance=copy.deepcopy(PROVENANCE) if strict else None, nesting=list(nesting),
                  links=list(links), generator="myosolid conformance corpus")
    return to_document(m)


def samples_for(solid):
    g = [b.maxima() for b in solid.bases]
    params = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    return params, solid.evaluate(params)


def base_cylinder():
    s = ms.cylinder(15.0, 120.0, shape=(4, 6, 4), degree=(3, 3, 3))
    p, x = samples_for(s)
    return ms.SolidRecord("whole", s, name="whole muscle", fibre_group="whole", sample_parameters=p,
                          sample_points=x)


def base_box():
    s = ms.box((20.0, 30.0, 40.0), shape=(3, 4, 5), degree=(2, 3, 2))
    return ms.SolidRecord("block", s, fibre_group="posterior")


def nested_pair():
    parent = base_cylinder()
    rng = np.random.default_rng(0)
    child_shape = (3, 6, 4)
    params = np.stack(np.meshgrid(np.linspace(0.0, 0.5, 3), np.arange(6) / 6, np.linspace(0.2, 0.8, 4),
                                  indexing="ij"), -1)
    params[..., 0] += rng.uniform(0, 0.01, size=child_shape) * (params[..., 0] > 0)
    cp = parent.solid.evaluate(params)
    cp[0] = cp[0, :1]  # the child's axis is the parent's axis: collapsed
    params[0, :, :, 1] = 0.0
    child = ms.SolidRecord("inner", ms.BSplineSolid((2, 3, 3), (ms.uniform_knots(3, 2), ms.uniform_knots(6, 3, True),
                                                               ms.uniform_knots(4, 3)), cp, (False, True, False)),
                           fibre_group="anterior")
    return parent, child, ms.NestingLink("inner", "whole", "control_points", params)


def linked_pair():
    """A trunk and a branch (format 1.1 links): two cylinders of one lattice, the branch on top of the trunk, so
    the branch's samples on its w = 0 cap are the trunk's points at the same (u, v) and w = 1, exactly."""
    trunk = ms.cylinder(15.0, 60.0, shape=(4, 6, 4), degree=(3, 3, 3))
    top = trunk.with_control_points(trunk.control_points + [0.0, 0.0, 60.0])
    recs = []
    for sid, s in (("trunk", trunk), ("branch", top)):
        p, x = samples_for(s)
        recs.append(ms.SolidRecord(sid, s, fibre_group="whole", sample_parameters=p, sample_points=x))
    bp = recs[1].sample_parameters[recs[1].sample_parameters[:, 2] == 0.0]
    ap = bp.copy()
    ap[:, 2] = 1.0
    return recs, [ms.CommonPointsLink("trunk", "branch", ap, bp)]


def undecided_box():
    """det J = 3((u - 0.3)^2 + 1e-7): positive, but too close to zero for the certificate to prove."""
    d = 1e-7
    c = [0.0, 0.09 + d, -0.12 + 2 * d, 0.37 + 3 * d]
    s = ms.box(shape=(4, 2, 2), degree=(3, 1, 1))
    cp = np.array(s.control_points)
    cp[..., 0] = np.array(c)[:, None, None]
    return ms.SolidRecord("tight", s.with_control_points(cp), fibre_group="whole")


def folded_box():
    s = ms.box((10.0, 10.0, 10.0), shape=(5, 5, 5), degree=2)
    cp = np.array(s.control_points)
    cp[2, 2, 2, 0], cp[3, 2, 2, 0] = cp[3, 2, 2, 0] + 3.0, cp[2, 2, 2, 0]
    return ms.SolidRecord("folded", s.with_control_points(cp), fibre_group="whole")


def left_handed_box():
    """The spec's minimal block mirrored in x: det J = -4000 everywhere (format 1.0 forbids it)."""
    s = ms.box((10.0, 10.0, 40.0), shape=(2, 2, 2), degree=1)
    cp = np.array(s.control_points)
    cp[..., 0] *= -1.0
    return ms.SolidRecord("mirrored", s.with_control_points(cp), fibre_group="whole")


def axis_clamped_only():
    """A cylinder whose u knots are clamped at the axis only: t_1 = t_2 = t_3 = 0, t_0 below, u = 1 unclamped."""
    s = ms.cylinder(15.0, 120.0, shape=(4, 6, 4), degree=(3, 3, 3))
    b = s.bases
    return ms.SolidRecord("whole", ms.BSplineSolid(s.degree, ([-1.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0], b[1].knots,
                                                              b[2].knots), s.control_points, s.periodic,
                                                   topology="cylinder"), fibre_group="whole")


def end_multiplicity_box():
    """An unclamped open w vector whose domain ends [t_2, t_6] = [1, 4] carry multiplicity p + 1 = 3."""
    s = ms.box((20.0, 30.0, 40.0), shape=(3, 4, 6), degree=(2, 3, 2))
    b = s.bases
    w = [0.0, 1.0, 1.0, 1.0, 2.0, 3.0, 4.0, 4.0, 4.0]
    return ms.SolidRecord("block", ms.BSplineSolid(s.degree, (b[0].knots, b[1].knots, w), s.control_points,
                                                   s.periodic), fibre_group="posterior")


def colliding_ids():
    """Ids that differ only in case and punctuation: distinct solids, distinct USD prims."""
    recs = []
    for n, sid in enumerate(["part-a", "part_a", "part.a", "Part_a", "part_a_2d"]):
        s = ms.box((10.0, 10.0, 10.0 + n), shape=(2, 2, 2), degree=1)
        recs.append(ms.SolidRecord(sid, s, fibre_group="whole"))
    return recs


def split_block():
    """A block (group whole) split at x = 10 into two compartments of its own (u, v, w) space."""
    whole = ms.box((20.0, 30.0, 40.0), shape=(2, 2, 2), degree=1)
    recs = [ms.SolidRecord("block", whole, fibre_group="whole")]
    links = []
    for sid, group, x0 in (("front", "anterior", 0.0), ("back", "posterior", 10.0)):
        part = ms.box((10.0, 30.0, 40.0), origin=(x0, 0.0, 0.0), shape=(2, 2, 2), degree=1)
        recs.append(ms.SolidRecord(sid, part, fibre_group=group))
        links.append(ms.embed(part, whole, child_id=sid, parent_id="block"))
    return recs, links


# base_cylinder's lattice is 4 x 6 x 4 and nested_pair's child's 3 x 6 x 4: in both, samples (0, j, k), rows
# j * 4 + k < 24, are the axis
N_V, N_W = 6, 4
OFF_AXIS = N_V * N_W


def axis_sample_cases(valid: dict, nested_samples: dict):
    """Cases of format revision 1.0.2: the collapse rule of #collapsed-axis on the axis samples and on the points
    that a sample_points link locates for a cylinder child, each copy measured from the copy of v index 0."""
    assert [s["control_points"]["shape"][1:3] for s in nested_samples["solids"]] == [[N_V, N_W]] * 2
    def moved(d, fn):
        d = copy.deepcopy(d)
        fn(d)
        return d

    def samples(d):
        return d["solids"][0]["samples"]["points"]["data"]

    def extent(d):
        return float(np.ptp(np.asarray(samples(d)).reshape(-1, 3), axis=0).max())

    row = 2 * N_W + 1          # sample (0, 2, 1): a copy of the axis point of w index 1
    # 1e-7 of the samples' extent: far over the collapse rule (1e-9 L), far under SAMPLE_RESIDUAL (1e-6 D)
    yield "valid/samples_axis_split", moved(valid, lambda d: samples(d).__setitem__(
        3 * row, samples(d)[3 * row] + 1e-7 * extent(d))), {
        "valid": True, "codes": [["SAMPLES_AXIS_SPLIT", "/solids/0/samples/points"]]}

    def euclidean(d):
        # 0.8e-9 L on x and on y: within 1e-9 L per coordinate, 1.13e-9 L as a distance
        off = 0.8e-9 * extent(d)
        samples(d)[3 * row] += off
        samples(d)[3 * row + 1] += off
    yield "valid/samples_axis_split_euclidean", moved(valid, euclidean), {
        "valid": True, "codes": [["SAMPLES_AXIS_SPLIT", "/solids/0/samples/points"]]}

    def together(d):
        # every copy of the axis point of w index 1 moved alike: the axis stays one point; the solid misses it
        for j in range(N_V):
            samples(d)[3 * (j * N_W + 1) + 2] += 0.5
    yield "valid/samples_axis_moved_together", moved(valid, together), {
        "valid": True, "codes": [["SAMPLE_RESIDUAL", "/solids/0/samples/points"]]}

    def link(d):
        return d["nesting"][0]["parameters"]["data"]

    # the child's row (0, 2, 1) moved 1e-6 along the parent's w: another point of the parent's axis
    yield "valid/nesting_axis_split", moved(nested_samples, lambda d: link(d).__setitem__(
        3 * row + 2, link(d)[3 * row + 2] + 1e-6)), {
        "valid": True, "codes": [["NESTING_AXIS_SPLIT", "/nesting/0/parameters"]]}

    def any_v(d):
        # the parent's axis is one point for every v: rows at u = 0 with different v locate one point
        for j in range(N_V):
            for k in range(N_W):
                link(d)[3 * (j * N_W + k)] = 0.0
                link(d)[3 * (j * N_W + k) + 1] = j / N_V
    yield "valid/nesting_axis_any_v", moved(nested_samples, any_v), {"valid": True, "codes": [], "strict": True}


def cases():
    """Yields (name, text or document, expected) where expected is {"valid", "codes", "options"}."""
    valid = muscle_doc([base_cylinder()])
    yield "valid/cylinder_with_samples", valid, {"valid": True, "codes": [], "strict": True}
    yield "valid/box_minimal", muscle_doc([base_box()], strict=False), {"valid": True, "codes": []}
    yield "valid/tube", muscle_doc([ms.SolidRecord("shell", ms.tube(5.0, 9.0, 50.0), fibre_group="marginal")]), \
        {"valid": True, "codes": [], "strict": True}
    p, c, link = nested_pair()
    nested = muscle_doc([p, c], [link])
    yield "valid/nested", nested, {"valid": True, "codes": [], "strict": True}
    d = copy.deepcopy(valid)
    d["format_version"] = "1.7"
    d["future_member"] = {"ignored": True}
    yield "valid/newer_minor", d, {"valid": True, "codes": [["VERSION_MINOR_NEWER", "/format_version"]]}
    d = copy.deepcopy(valid)
    d["extensions_used"] = ["ACME_colour"]
    yield "valid/extension_used", d, {"valid": True, "codes": [["EXTENSION_USED_UNKNOWN", "/extensions_used/0"]]}
    d = copy.deepcopy(valid)
    d["colour"] = "red"
    yield "valid/unknown_member", d, {"valid": True, "codes": [["SCHEMA_UNKNOWN_MEMBER", "/colour"]]}
    d = muscle_doc([undecided_box()])
    yield "valid/jacobian_undecided", d, {"valid": True, "codes": [["JACOBIAN_UNDECIDED", "/solids/0/control_points"]]}
    d = copy.deepcopy(valid)
    pts = d["solids"][0]["samples"]["points"]["data"]
    pts[3 * OFF_AXIS + 2] += 0.5     # a sample off the axis: an axis sample would split it (SAMPLES_AXIS_SPLIT)
    yield "valid/sample_residual", d, {"valid": True, "codes": [["SAMPLE_RESIDUAL", "/solids/0/samples/points"]]}
    d = copy.deepcopy(valid)
    d["solids"][0]["fibres"]["group"] = "deep"
    yield "valid/fibre_group_unknown", d, {"valid": True,
                                           "codes": [["FIBRE_GROUP_UNKNOWN", "/solids/0/fibres/group"]]}
    yield "valid/not_certified", muscle_doc([base_cylinder()]), {
        "valid": True, "codes": [["JACOBIAN_NOT_CERTIFIED", "/solids/0/control_points"]],
        "options": {"certify_budget": 100}}
    # 1.0.1: u clamped at the axis only (#collapsed-axis); p + 1 at the domain ends of an unclamped vector
    # (#knots-multiplicity); ids that look alike (#usd-names)
    yield "valid/axis_clamped_at_axis_only", muscle_doc([axis_clamped_only()]), {"valid": True, "codes": []}
    yield "valid/knot_end_multiplicity", muscle_doc([end_multiplicity_box()]), {"valid": True, "codes": []}
    yield "valid/ids_alike", muscle_doc(colliding_ids()), {"valid": True, "codes": []}
    # JSON Schema counts 2.0 as an integer, so a reader must accept integer-valued numbers where integers go
    d = muscle_doc([base_box()], strict=False)
    d["solids"][0]["degree"] = [2.0, 3, 2.0]
    d["solids"][0]["control_points"]["shape"] = [3.0, 4, 5, 3.0]
    yield "valid/integers_as_decimals", d, {"valid": True, "codes": []}
    p2, c2, _ = nested_pair()
    nested_samples = muscle_doc([p2, c2], [ms.embed(c2.solid, p2.solid, stores="sample_points", child_id="inner",
                                                    parent_id="whole")])
    yield "valid/nested_samples", nested_samples, {"valid": True, "codes": [], "strict": True}
    # SAMPLE_RESIDUAL measures Euclidean distance against the diagonal of the control lattice's bounding box:
    # 0.6e-6 of the diagonal on each coordinate is under 1e-6 per coordinate but 1.04e-6 as a distance.
    d = copy.deepcopy(valid)
    cp = np.asarray(d["solids"][0]["control_points"]["data"]).reshape(-1, 3)
    diag = float(np.linalg.norm(np.ptp(cp, axis=0)))
    pts = d["solids"][0]["samples"]["points"]["data"]
    for c in range(3):
        pts[3 * (OFF_AXIS + 7) + c] += 0.6e-6 * diag
    yield "valid/sample_residual_euclidean", d, {"valid": True,
                                                 "codes": [["SAMPLE_RESIDUAL", "/solids/0/samples/points"]]}

    # 1.0.2: the n_v axis samples of one w index are one point stored n_v times (#axis-samples), and the rows of
    # a cylinder child's axis in a sample_points link locate one point of the parent (#nesting); warnings
    yield from axis_sample_cases(valid, nested_samples)

    recs, links = split_block()
    split = muscle_doc(recs, links)
    yield "valid/compartments", split, {"valid": True, "codes": [], "strict": True}

    # 1.1: links (#links)
    lrecs, llinks = linked_pair()
    linked = muscle_doc(lrecs, links=llinks)
    yield "valid/linked", linked, {"valid": True, "codes": [], "strict": True}
    d = copy.deepcopy(linked)
    d["format_version"] = d["min_reader_version"] = "1.0"
    yield "valid/links_version", d, {"valid": True, "codes": [["LINKS_VERSION", "/links"]]}

    text = dumps(valid)
    yield "invalid/parse_error", text[: len(text) // 2], {"codes": [["JSON_PARSE_ERROR", ""]]}
    yield "invalid/duplicate_key", text.replace('"units": "mm",', '"units": "mm",\n  "units": "mm",'), \
        {"codes": [["JSON_DUPLICATE_KEY", ""]]}
    yield "invalid/nan", text.replace('"data": [\n', '"data": [\n        NaN,\n', 1), \
        {"codes": [["JSON_NON_FINITE", ""]]}
    yield "invalid/overflow", text.replace('"data": [\n', '"data": [\n        1E999,\n', 1), \
        {"codes": [["JSON_NON_FINITE", ""]]}
    yield "invalid/not_object", "[1, 2, 3]\n", {"codes": [["JSON_NOT_OBJECT", ""]]}
    yield "invalid/too_large", text, {"codes": [["DOCUMENT_TOO_LARGE", ""]], "options": {"document_bytes": 1000}}

    # read limits (#limits), each one past its limit
    deep = copy.deepcopy(valid)
    deep["extras"] = {"deep": json.loads("[" * 64 + "]" * 64)}       # 64 arrays in extras: depth 66
    yield "invalid/too_deep", deep, {"codes": [["DOCUMENT_TOO_DEEP", ""]]}
    yield "invalid/number_too_long", text.replace('"data": [\n', '"data": [\n        1' + "0" * 400 + ",\n", 1), \
        {"codes": [["NUMBER_TOO_LONG", ""]]}
    wide = copy.deepcopy(valid)
    wide["extras"] = {"names": ["x"] * 1001}
    yield "invalid/list_too_long", wide, {"codes": [["LIST_TOO_LONG", "/extras/names"]]}
    yield "invalid/lone_surrogate", text.replace('"name": "synthetic"', '"name": "\\ud800"', 1), \
        {"codes": [["STRING_NOT_UNICODE", "/muscle/name"]]}

    def mutate(name, fn, codes, **extra):
        d = copy.deepcopy(valid)
        fn(d)
        return f"invalid/{name}", d, {"codes": codes, **extra}

    yield mutate("format_unknown", lambda d: d.update(format="gltf"), [["FORMAT_UNKNOWN", "/format"]])
    # a pattern's `$` matches only at the very end (ECMA-262), not before a final newline as in Python's re
    yield mutate("id_trailing_newline", lambda d: d["solids"][0].update(id="whole\n"),
                 [["SCHEMA_PATTERN", "/solids/0/id"]])
    yield mutate("version_invalid", lambda d: d.update(format_version="one"), [["VERSION_INVALID", "/format_version"]])
    yield mutate("version_major", lambda d: d.update(format_version="2.0"),
                 [["VERSION_MAJOR_UNSUPPORTED", "/format_version"]])
    yield mutate("min_reader", lambda d: d.update(min_reader_version="1.5"),
                 [["MIN_READER_VERSION_UNMET", "/min_reader_version"]])
    yield mutate("extension_required", lambda d: d.update(extensions_required=["ACME_magic"]),
                 [["EXTENSION_REQUIRED_UNKNOWN", "/extensions_required/0"],
                  ["EXTENSION_REQUIRED_NOT_USED", "/extensions_required/0"]])
    yield mutate("missing_units", lambda d: d.pop("units"), [["SCHEMA_REQUIRED_MISSING", ""]])
    yield mutate("degree_type", lambda d: d["solids"][0].update(degree="3"), [["SCHEMA_TYPE", "/solids/0/degree"]])
    yield mutate("topology_enum", lambda d: d["solids"][0].update(topology="sphere"),
                 [["SCHEMA_ENUM", "/solids/0/topology"]])
    yield mutate("units_const", lambda d: d.update(units="cm"), [["SCHEMA_CONST", "/units"]])
    yield mutate("fma_pattern", lambda d: d["muscle"].update(fma_id="22558"), [["SCHEMA_PATTERN", "/muscle/fma_id"]])
    yield mutate("degree_range", lambda d: d["solids"][0].update(degree=[0, 3, 3]),
                 [["SCHEMA_RANGE", "/solids/0/degree/0"]])
    yield mutate("degree_length", lambda d: d["solids"][0].update(degree=[3, 3]),
                 [["SCHEMA_LENGTH", "/solids/0/degree"]])
    yield mutate("extensions_unique", lambda d: d.update(extensions_used=["ACME_a", "ACME_a"]),
                 [["SCHEMA_UNIQUE", "/extensions_used"], ["EXTENSION_USED_UNKNOWN", "/extensions_used/0"],
                  ["EXTENSION_USED_UNKNOWN", "/extensions_used/1"]])
    yield mutate("data_type", lambda d: d["solids"][0]["control_points"]["data"].__setitem__(7, "x"),
                 [["SCHEMA_TYPE", "/solids/0/control_points/data/7"]])

    def drop(d):
        del d["solids"][0]["control_points"]["data"][-3:]
    yield mutate("data_length", drop, [["ARRAY_DATA_LENGTH", "/solids/0/control_points/data"]])

    def shape2(d):
        cp = d["solids"][0]["control_points"]
        cp["shape"] = [4, 6, 6, 2]
    yield mutate("array_shape", shape2, [["ARRAY_SHAPE", "/solids/0/control_points/shape"]])
    yield mutate("array_too_large", lambda d: d["solids"][0]["control_points"].update(shape=[100000, 1000, 1000, 3]),
                 [["ARRAY_TOO_LARGE", "/solids/0/control_points/shape"]])
    yield mutate("coordinate_too_large", lambda d: d["solids"][0]["control_points"]["data"].__setitem__(15, 1e308),
                 [["COORDINATE_TOO_LARGE", "/solids/0/control_points/data/15"]])
    yield mutate("duplicate_id", lambda d: d["solids"].append(copy.deepcopy(d["solids"][0])),
                 [["SOLID_ID_DUPLICATE", "/solids/1/id"]])
    yield mutate("topology_periodic", lambda d: d["solids"][0].update(periodic=[False, False, False]),
                 [["TOPOLOGY_PERIODIC", "/solids/0/periodic"]])
    yield mutate("knot_count", lambda d: d["solids"][0]["knots"]["u"].pop(), [["KNOT_COUNT", "/solids/0/knots/u"]])

    def decreasing(d):
        k = d["solids"][0]["knots"]["w"]
        k[4], k[5] = 0.9, 0.4
        k.insert(5, 0.6)
        k.pop()
    yield mutate("knot_decreasing", decreasing, [["KNOT_DECREASING", "/solids/0/knots/w"]])

    def multiplicity(d):
        d["solids"][0]["knots"]["w"] = [0, 0, 0, 0, 0.5, 0.5, 0.5, 0.5, 1, 1, 1, 1]
    yield mutate("knot_multiplicity", multiplicity, [["KNOT_MULTIPLICITY", "/solids/0/knots/w"]])

    def empty_domain(d):
        d["solids"][0]["knots"]["u"] = [0.0] * 8
    yield mutate("knot_domain_empty", empty_domain, [["KNOT_DOMAIN_EMPTY", "/solids/0/knots/u"]])

    def lattice(d):
        d["solids"][0]["knots"]["v"] = [0.0, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9, 1.0]
    yield mutate("lattice_shape", lattice, [["LATTICE_SHAPE", "/solids/0/control_points/shape"]])

    def spread(d):
        d["solids"][0]["control_points"]["data"][3 * 4 + 0] += 1.0  # point (0, 1, 0), x
    yield mutate("axis_not_collapsed", spread, [["AXIS_NOT_COLLAPSED", "/solids/0/control_points"]])

    def unclamped(d):
        d["solids"][0]["knots"]["u"] = [-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0]
    yield mutate("axis_not_clamped", unclamped, [["AXIS_NOT_CLAMPED", "/solids/0/knots/u"]])

    def few_samples(d):
        s = d["solids"][0]["samples"]
        for k in ("parameters", "points"):
            s[k]["shape"][0] -= 1
            del s[k]["data"][-3:]
    yield mutate("samples_count", few_samples, [["SAMPLES_COUNT", "/solids/0/samples/parameters/shape"]])

    def points_count(d):
        s = d["solids"][0]["samples"]["points"]
        s["shape"][0] -= 1
        del s["data"][-3:]
    yield mutate("samples_points_count", points_count,
                 [["SAMPLES_POINTS_COUNT", "/solids/0/samples/points/shape"]])

    def out_of_domain(d):
        d["solids"][0]["samples"]["parameters"]["data"][9] = 1.5
    yield mutate("sample_out_of_domain", out_of_domain,
                 [["SAMPLE_OUT_OF_DOMAIN", "/solids/0/samples/parameters/data/9"]])
    yield "invalid/jacobian_folded", muscle_doc([folded_box()]), {
        "codes": [["JACOBIAN_FOLDED", "/solids/0/control_points"]]}
    yield "invalid/left_handed", muscle_doc([left_handed_box()]), {
        "codes": [["JACOBIAN_NEGATIVE", "/solids/0/control_points"]]}

    def spread_euclidean(d):
        # 0.8e-9 L on x and on y: within 1e-9 L per coordinate, 1.13e-9 L as a distance (#collapsed-axis)
        cp = np.asarray(d["solids"][0]["control_points"]["data"]).reshape(-1, 3)
        off = 0.8e-9 * float(np.ptp(cp, axis=0).max())
        data = d["solids"][0]["control_points"]["data"]
        data[3 * 4 + 0] += off
        data[3 * 4 + 1] += off
    yield mutate("axis_not_collapsed_euclidean", spread_euclidean, [["AXIS_NOT_COLLAPSED", "/solids/0/control_points"]])

    def nest(fn, codes, name):
        d = copy.deepcopy(nested)
        fn(d)
        return f"invalid/{name}", d, {"codes": codes}

    yield nest(lambda d: d["nesting"][0].update(parent="nobody"), [["NESTING_TARGET_MISSING", "/nesting/0/parent"]],
               "nesting_target")
    yield nest(lambda d: d["nesting"][0].update(parent="inner"), [["NESTING_SELF", "/nesting/0/child"]],
               "nesting_self")
    back = {"shape": [4, 6, 4, 3], "data": [0.5] * (4 * 6 * 4 * 3)}
    yield nest(lambda d: d["nesting"].append({"child": "whole", "parent": "inner", "stores": "control_points",
                                              "parameters": back}),
               [["NESTING_CYCLE", "/nesting/0"]], "nesting_cycle")

    def cycle_with_tail(d):
        # third -> inner -> whole -> inner: one cycle, reported once, at the link of its smallest child id
        d["nesting"].append({"child": "whole", "parent": "inner", "stores": "control_points", "parameters": back})
        third = copy.deepcopy(d["solids"][1])
        third["id"] = "third"
        d["solids"].append(third)
        d["nesting"].append(dict(copy.deepcopy(d["nesting"][0]), child="third", parent="inner"))
    yield nest(cycle_with_tail, [["NESTING_CYCLE", "/nesting/0"]], "nesting_cycle_tail")

    def two_parents(d):
        third = copy.deepcopy(d["solids"][1])
        third["id"] = "third"
        d["solids"].append(third)
        d["nesting"].append(dict(copy.deepcopy(d["nesting"][0]), parent="third"))
    yield nest(two_parents, [["NESTING_MULTIPLE_PARENTS", "/nesting/1/child"]], "nesting_two_parents")

    def nshape(d):
        p = d["nesting"][0]["parameters"]
        p["shape"] = [3, 6, 2, 6]
    yield nest(nshape, [["NESTING_SHAPE", "/nesting/0/parameters/shape"]], "nesting_shape")

    def samples_shape(d):
        link = d["nesting"][0]
        link["stores"] = "sample_points"
        n = 3 * 6 * 4 - 1            # the child has 72 control points, so 72 samples; one missing
        link["parameters"] = {"shape": [n, 3], "data": [0.25, 0.5, 0.5] * n}
    yield nest(samples_shape, [["NESTING_SHAPE", "/nesting/0/parameters/shape"]], "nesting_samples_shape")

    def ndomain(d):
        d["nesting"][0]["parameters"]["data"][4] = -0.25
    yield nest(ndomain, [["NESTING_OUT_OF_DOMAIN", "/nesting/0/parameters/data/3"]], "nesting_domain")

    lrecs, llinks = linked_pair()
    linked = muscle_doc(lrecs, links=llinks)

    def link(fn, codes, name):
        d = copy.deepcopy(linked)
        fn(d["links"][0] if fn.__code__.co_argcount == 1 and name != "link_duplicate" else d)
        return f"invalid/{name}", d, {"codes": codes}

    yield link(lambda k: k.update(b="nobody"), [["LINK_TARGET_MISSING", "/links/0/b"]], "link_target")
    yield link(lambda k: k.update(b="trunk"), [["LINK_SELF", "/links/0/b"]], "link_self")
    yield link(lambda k: k["b_parameters"].update(shape=[1, 3], data=k["b_parameters"]["data"][:3]),
               [["LINK_SHAPE", "/links/0/b_parameters/shape"]], "link_shape")
    yield link(lambda d: d["links"].append(dict(copy.deepcopy(d["links"][0]), a="branch", b="trunk",
                                                a_parameters=d["links"][0]["b_parameters"],
                                                b_parameters=d["links"][0]["a_parameters"])),
               [["LINK_DUPLICATE", "/links/1/b"]], "link_duplicate")
    yield link(lambda k: k["a_parameters"]["data"].__setitem__(0, 1.25),
               [["LINK_OUT_OF_DOMAIN", "/links/0/a_parameters/data/0"]], "link_domain")
    yield link(lambda k: k["b_parameters"]["data"].__setitem__(7, 0.3),
               [["LINK_NOT_SAMPLES", "/links/0/b_parameters/data/6"]], "link_not_samples")
    # the last common point (on the rim, u = 1) moved round in v on the trunk by 1/60: 15 mm x 2 pi / 60 off
    yield link(lambda k: k["a_parameters"]["data"].__setitem__(70, k["a_parameters"]["data"][70] + 1 / 60),
               [["LINK_GAP", "/links/0/b_parameters/data/69"]], "link_gap")

    # document checks (#orientation, #compartments, #architecture-report)
    yield mutate("origin_sense", lambda d: d["muscle"].update(origin="distal"),
                 [["ORIGIN_SENSE", "/solids/0/knots/w"]])

    def reversed_child(d):
        # the child's fibres run from the parent's insertion to its origin: w (and v, to stay right-handed)
        # reversed, in the child's lattice and in its nesting parameters alike
        for arr in (d["solids"][1]["control_points"], d["nesting"][0]["parameters"]):
            a = np.asarray(arr["data"]).reshape(arr["shape"])
            arr["data"] = a[:, ::-1, ::-1].ravel().tolist()
    yield nest(reversed_child, [["FIBRES_AGAINST_PARENT", "/solids/1/fibres"]], "fibres_against_parent")

    def drop_back(d):
        del d["solids"][2]
        del d["nesting"][1]
    d = copy.deepcopy(split)
    drop_back(d)
    d["solids"].append(dict(copy.deepcopy(split["solids"][1]), id="front_too", fibres={"direction": "w",
                                                                                       "group": "marginal"}))
    d["nesting"].append(dict(copy.deepcopy(split["nesting"][0]), child="front_too"))
    # the volumes still add up (two halves), so only sampling finds the gap and the overlap
    yield "invalid/compartments_gap_overlap", d, {"codes": [["COMPARTMENTS_GAP", "/solids/0"],
                                                            ["COMPARTMENTS_OVERLAP", "/solids/0"]]}
    d = copy.deepcopy(split)
    drop_back(d)         # the back half only half filled: a quarter of the block has no compartment
    quarter = ms.box((5.0, 30.0, 40.0), origin=(10.0, 0.0, 0.0), shape=(2, 2, 2), degree=1)
    q = muscle_doc([ms.SolidRecord("back_half", quarter, fibre_group="posterior")])["solids"][0]
    d["solids"].append(q)
    d["nesting"].append(to_document(ms.Muscle(
        solids={"block": recs[0], "back_half": ms.SolidRecord("back_half", quarter)},
        nesting=[ms.embed(quarter, recs[0].solid, child_id="back_half", parent_id="block")]))["nesting"][0])
    yield "invalid/compartment_missing", d, {"codes": [["COMPARTMENTS_VOLUME", "/solids/0"],
                                                       ["COMPARTMENTS_GAP", "/solids/0"]]}
    arch = copy.deepcopy(split)
    report = {k: v for k, v in ms.architecture(from_document(arch), n_fibres=50, seed=3)["solids"]["front"].items()
              if k != "fibre_group"}
    arch["solids"][1]["architecture_report"] = report
    yield "valid/architecture_report", copy.deepcopy(arch), {"valid": True, "codes": []}
    bad = copy.deepcopy(arch)
    bad["solids"][1]["architecture_report"]["volume_mm3"] *= 1.01
    yield "invalid/architecture_mismatch", bad, {"codes": [["ARCHITECTURE_MISMATCH",
                                                            "/solids/1/architecture_report/volume_mm3"]]}
    bad = copy.deepcopy(arch)
    bad["solids"][1]["architecture_report"]["method"]["n_fibres"] = 0
    yield "invalid/architecture_invalid", bad, {"codes": [["ARCHITECTURE_INVALID",
                                                           "/solids/1/architecture_report"]]}

    d = copy.deepcopy(valid)
    del d["provenance"]["license"]
    yield "invalid/strict_missing_license", d, {"codes": [["STRICT_MISSING", "/provenance"]], "strict": True,
                                                 "valid_without_strict": True}
    d = copy.deepcopy(valid)
    d["provenance"]["license"] = "Beerware-ish"
    yield "invalid/strict_license_unknown", d, {"codes": [["LICENSE_UNKNOWN", "/provenance/license"]],
                                                "strict": True, "valid_without_strict": True}

    def many(d):
        d.update(units="cm", format_version="1.0")
        d["muscle"]["fma_id"] = "x"
        d["solids"][0].update(topology="sphere", degree="3")
    yield mutate("report_truncated", many, [["REPORT_TRUNCATED", ""]], options={"max_issues": 2})


# The JSON Schema's verdict on each case, stated by hand (README.md, "schema_valid"): cases refused before the
# schema could judge them (bytes that are no JSON object) are None; these are the ones the schema refuses.
READ_PHASE = {"invalid/parse_error", "invalid/duplicate_key", "invalid/nan", "invalid/overflow", "invalid/too_large",
              "invalid/too_deep", "invalid/number_too_long", "invalid/list_too_long", "invalid/lone_surrogate"}
SCHEMA_INVALID = {"invalid/not_object", "invalid/format_unknown", "invalid/version_invalid", "invalid/missing_units",
                  "invalid/degree_type", "invalid/topology_enum", "invalid/units_const", "invalid/fma_pattern",
                  "invalid/degree_range", "invalid/degree_length", "invalid/extensions_unique", "invalid/data_type",
                  "invalid/id_trailing_newline",
                  "invalid/report_truncated"}
STRICT_SCHEMA_INVALID = {"invalid/strict_missing_license"}

# Test vectors: every solid of every valid case evaluated on this grid of normalised parameters (README.md).
VECTOR_GRID = (0.0, 0.137, 0.421, 0.768, 1.0)


def vectors(doc: dict) -> dict:
    """Points, Jacobians, det J, volume and certificate status of each solid, computed by the reference."""
    g = np.array(VECTOR_GRID)
    params = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    out = {}
    for rid, rec in from_document(doc).solids.items():
        s = rec.solid
        J = s.jacobian(params)
        out[rid] = {"parameters": params.tolist(), "points": s.evaluate(params).tolist(),
                    "jacobians": J.tolist(), "det_j": np.linalg.det(J).tolist(),
                    "volume_mm3": s.signed_volume(), "certificate": s.jacobian_certificate().status}
    return {"grid": list(VECTOR_GRID), "solids": out}


def _same(path: Path, content: str, check: bool) -> bool:
    """The file holds ``content``; when checking, up to the rounding another machine's arithmetic gives (the
    inversion that finds nesting parameters stops at its tolerance: about 1e-8 apart between machines)."""
    old = path.read_text(encoding="utf-8")
    if old == content or not check:
        return old == content
    sys.path.insert(0, str(HERE.parent))
    try:
        from rounding import numbers_differ
    finally:
        sys.path.pop(0)
    return numbers_differ(old.encode(), content.encode()) is None


def write(check: bool = False) -> list[str]:
    stale = []
    seen = set()
    for name, doc, expected in cases():
        text = doc if isinstance(doc, str) else dumps(doc)
        expected = dict(expected, schema_valid=None if name in READ_PHASE else name not in SCHEMA_INVALID)
        if name in STRICT_SCHEMA_INVALID or expected.get("strict"):
            expected["strict_schema_valid"] = name not in STRICT_SCHEMA_INVALID
        exp = json.dumps(expected, indent=2, sort_keys=True) + "\n"
        files = [(HERE / f"{name}.myosolid.json", text), (HERE / f"{name}.expected.json", exp)]
        if expected.get("valid"):
            files.append((HERE / f"{name}.vectors.json", json.dumps(vectors(doc), separators=(",", ":")) + "\n"))
        for path, content in files:
            seen.add(path)
            if not path.exists() or not _same(path, content, check):
                stale.append(str(path.relative_to(HERE)))
                if not check:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(content, encoding="utf-8")
    extra = [p for p in HERE.glob("*/*.json") if p not in seen]
    stale += [f"{p.relative_to(HERE)} (not generated)" for p in extra]
    return stale


if __name__ == "__main__":
    check = "--check" in sys.argv
    stale = write(check=check)
    if check and stale:
        print("stale conformance files:\n  " + "\n  ".join(stale))
        sys.exit(1)
    what, state = ("checked", "stale") if check else ("written", "changed")
    print(f"conformance corpus {what}: {len(stale)} files {state}")
