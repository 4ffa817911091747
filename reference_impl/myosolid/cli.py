"""The ``myosolid`` command line.

Exit codes: 0 success; 1 the input was refused (a clear message with a stable
code is printed); 2 usage error or internal failure.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ._errors import MyosolidError, ParameterError

__all__ = ["main", "build_parser"]


def _progress():
    """A printer that stamps each line with the seconds since it was made (progress on long work)."""
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        print(f"[{time.perf_counter() - t0:5.1f} s] {msg}", flush=True)
    return say


def _bundled_source(name: str) -> Path:
    """A mesh of the bundled catalogue sources (muscles/sources in a checkout)."""
    here = Path(__file__).resolve()
    for root in (here.parents[2], Path.cwd()):
        p = root / "muscles" / "sources" / name
        if p.exists():
            return p
    raise MyosolidError(f"bundled source data not found: muscles/sources/{name} (run from a checkout)",
                        code="SOURCE_NOT_FOUND")


def _cmd_demo(args: argparse.Namespace) -> int:
    """Reconstruct the bundled Visible Human Female soleus, move its samples, refit, and write the results."""
    from ._atomic import atomic_write_bytes, atomic_write_text
    from ._document import save
    from ._reconstruct import reconstruct_mesh, reconstruction_muscle

    out = Path(args.output)
    say = _progress()

    src = _bundled_source("visible-human-du-soleus/VHF_Right_Muscle_Soleus_smooth.stl.xz")
    say(f"source: {src.name} (Visible Human Female right soleus, University of Denver, CC BY 4.0)")
    frame = {"description": "Visible Human Female frame as released by the University of Denver (mm), origin "
                            "arbitrary (image coordinates)",
             "axes": {"x": "right", "y": "anterior", "z": "superior"}, "handedness": "right"}
    rec = reconstruct_mesh(src, spacing=10.0, frame=frame, origin="proximal", progress=say)
    muscle = reconstruction_muscle(
        rec, source_path=src, name="soleus", side="right", species="Homo sapiens", license="CC-BY-4.0",
        attribution="Soleus geometry: University of Denver Center for Orthopaedic Biomechanics, Visible Human "
                    "lower-extremity geometry (Andreassen et al. 2023), from NLM Visible Human Project cryosections; "
                    "CC BY 4.0.",
        frame=frame)
    doc = save(muscle, out / "vhf_soleus.myosolid.json")
    import json
    atomic_write_text(out / "vhf_soleus.report.json", json.dumps(rec.report, indent=2) + "\n")
    say(f"wrote {doc} and the fit report")
    solid = rec.solid
    atomic_write_bytes(out / "vhf_soleus.stl", solid.boundary_mesh((4, 96, 124)).export(file_type="stl"))
    # Direct manipulation: pull the distal (w = 1) end 15 mm further along the muscle, blending to
    # nothing at the proximal end, and refit through the kept factorisation.
    fit, samples = rec.fit, rec.samples
    w = fit.sample_parameters[:, 2:3]
    axis_dir = rec.cvsf.direction
    moved = samples + 15.0 * w * axis_dir
    t = time.perf_counter()
    stretched = fit.solid(moved)
    dt = time.perf_counter() - t
    v0, v1 = solid.volume(), stretched.volume()
    say(f"moved all {len(samples)} samples (distal end +15 mm) and refitted in {dt * 1e3:.2f} ms: volume "
        f"{v0 / 1000:.1f} -> {v1 / 1000:.1f} cm^3 ({100 * (v1 / v0 - 1):+.1f} %), det J "
        f"{stretched.jacobian_certificate().status}")
    atomic_write_bytes(out / "vhf_soleus_stretched.stl",
                       stretched.boundary_mesh((4, 96, 124)).export(file_type="stl"))
    say(f"wrote {out / 'vhf_soleus.stl'} and {out / 'vhf_soleus_stretched.stl'}")
    say("validate it with: myosolid validate " + str(doc))
    return 0


class _Usage(Exception):
    """A usage error found by a command (exit 2), with its code."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def _same_file(a, b) -> bool:
    a, b = Path(a), Path(b)
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def _not_an_input(output, *inputs, option: str = "-o") -> None:
    """Refuse an output that is one of the inputs (it would be destroyed): ``OUTPUT_IS_INPUT``, exit 2."""
    for i in inputs:
        if output is not None and i is not None and _same_file(output, i):
            raise _Usage("OUTPUT_IS_INPUT", f"{option} {output} is also {i}: write somewhere else")


def _existing(*paths) -> None:
    for p in paths:
        if p is not None and not Path(p).exists():
            raise _Usage("FILE_UNREADABLE", f"{p}: no such file or folder")


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: need a positive integer")
    return n


def _document_paths(paths: list[str]) -> list[Path]:
    """Files named, and every *.myosolid.json under folders named (recursively, sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(p.rglob("*.myosolid.json")))
            out.extend(sorted(q for ext in ("usd", "usda", "usdc") for q in p.rglob(f"*.myosolid.{ext}")))
        else:
            out.append(p)
    return out


def _certify_mode(text: str) -> str:
    from ._validate import certify_mode

    try:
        certify_mode(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[1]) from None
    return text


def _cmd_validate(args: argparse.Namespace) -> int:
    """Validate muscle documents: exit 0 if clean, 1 if errors (or warnings under --strict), 2 on usage errors."""
    from ._report_formats import render
    from ._validate import validate_file

    _existing(*args.paths)
    paths = _document_paths(args.paths)
    if not paths:
        print("myosolid validate: no documents found (looked for *.myosolid.json)", file=sys.stderr)
        if args.output:   # an empty report, so that a CI step uploading it finds a file
            from ._atomic import atomic_write_text
            atomic_write_text(args.output, render([], args.format, strict=args.strict))
        return 2
    _not_an_input(args.output, *paths)
    reports = []
    for n, p in enumerate(paths, 1):
        if len(paths) > 3 and args.format == "text" and sys.stderr.isatty():
            print(f"\r[{n}/{len(paths)}] {p}", end="", file=sys.stderr, flush=True)
        if p.suffix in (".usd", ".usda", ".usdc"):
            from ._usd import validate_usd
            reports.append(validate_usd(p, strict=args.strict, max_issues=args.max_issues))
        else:
            reports.append(validate_file(p, strict=args.strict, certify=args.certify, max_issues=args.max_issues))
    if len(paths) > 3 and args.format == "text" and sys.stderr.isatty():
        print(file=sys.stderr)
    text = render(reports, args.format, strict=args.strict)
    if args.output:
        from ._atomic import atomic_write_text
        atomic_write_text(args.output, text)
        if args.format != "text":
            print(render(reports, "text", strict=args.strict), end="")
    else:
        print(text, end="")
    return 0 if all(r.valid for r in reports) else 1


def _load_muscle(path):
    """A muscle from a document, or from a USD stage written by myosolid (imported losslessly)."""
    from ._outputs import SUFFIXES

    if Path(path).suffix.lower() in SUFFIXES["usd"]:
        from ._usd import import_usd
        return import_usd(path)
    from ._document import load
    return load(path)


def _cmd_info(args: argparse.Namespace) -> int:
    """Summarise a muscle document: solids, lattice shapes, volumes, bounding box, fibre groups, nesting, links."""
    import json

    muscle = _load_muscle(args.file)
    solids: list[dict[str, Any]] = []
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for rec in muscle.solids.values():
        s = rec.solid
        mesh_box = s.evaluate_grid(*(np.linspace(0, 1, 17),) * 3).reshape(-1, 3)
        b = np.stack([mesh_box.min(axis=0), mesh_box.max(axis=0)])
        lo, hi = np.minimum(lo, b[0]), np.maximum(hi, b[1])
        solids.append({"id": rec.id, "topology": s.topology, "lattice": list(s.shape), "degree": list(s.degree),
                       "control_points": s.n_control_points, "volume_mm3": s.volume(),
                       "fibre_group": rec.fibre_group, "bounding_box_mm": b.tolist(),
                       "samples": None if rec.sample_parameters is None else int(rec.sample_parameters.shape[0])})
    info: dict[str, Any] = {
        "file": str(args.file), "format_version": muscle.format_version, "muscle": muscle.muscle,
        "units": muscle.units, "frame": muscle.frame.get("description"), "solids": solids,
        "fibre_groups": muscle.fibre_groups(), "bounding_box_mm": [lo.tolist(), hi.tolist()],
        "nesting": [{"child": n.child, "parent": n.parent, "stores": n.stores} for n in muscle.nesting],
        "links": [{"a": k.a, "b": k.b, "common_points": int(len(k.a_parameters))} for k in muscle.links],
        "license": (muscle.provenance or {}).get("license")}
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    m = muscle.muscle
    print(f"{args.file}: {m.get('name')} ({m.get('side', 'side not given')}), format {muscle.format_version}, "
          f"units {muscle.units}")
    print(f"  frame: {info['frame']}")
    if info["license"]:
        print(f"  licence: {info['license']}")
    for e in solids:
        print(f"  solid {e['id']}: {e['topology']}, lattice {'x'.join(map(str, e['lattice']))}, degree "
              f"{tuple(e['degree'])}, volume {e['volume_mm3'] / 1000:.3f} cm^3, fibre group {e['fibre_group']}")
    print(f"  bounding box (mm): {np.round(lo, 2).tolist()} to {np.round(hi, 2).tolist()}")
    for n in info["nesting"]:
        print(f"  nesting: {n['child']} in {n['parent']} (stores {n['stores']})")
    for k in info["links"]:
        print(f"  link: {k['b']} joined to {k['a']} at {k['common_points']} common points (one body)")
    return 0


def _cmd_format(args: argparse.Namespace) -> int:
    """Rewrite documents in canonical form (or, with --check, list those that are not)."""
    import json

    from ._atomic import atomic_write_text
    from ._document import dumps
    from ._validate import validate_bytes

    _existing(*args.paths)
    paths = _document_paths(args.paths)
    changed = invalid = 0
    for p in paths:
        data = p.read_bytes()
        report = validate_bytes(data, path=str(p), certify="auto:0")   # det J sampled, not proven: cheap
        if report.counts["error"]:   # the validator's verdict: a document load would refuse is never rewritten
            first = next(i for i in report.issues if i.severity == "error")
            invalid += 1
            print(f"{p}: not {'checked' if args.check else 'rewritten'} (invalid): {report.counts['error']} errors, "
                  f"first [{first.code}] {first.pointer or '/'}: {first.message}; run myosolid validate",
                  file=sys.stderr)
            continue
        text = data.decode("utf-8-sig")
        doc = json.loads(text)
        canon = dumps(doc)
        if canon != text:
            changed += 1
            if args.check:
                print(f"{p}: not canonical")
            else:
                atomic_write_text(p, canon)
                print(f"{p}: reformatted")
    bad = f", {invalid} invalid (left as they are)" if invalid else ""
    if args.check:
        print(f"{len(paths)} files checked, {changed} not canonical{bad}")
        return 1 if changed or invalid else 0
    print(f"{len(paths)} files, {changed} reformatted{bad}")
    return 1 if invalid else 0


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    """Reconstruct a muscle solid from a closed surface mesh by axial contours; write a document and a fit report.

    With --tracts (tractography) or --bundles (digitised fibre bundles) the tracts are cleaned against the mesh
    (cut at the surface, filtered, oriented, extrapolated) and fibre-aligned box solids, one per fibre group, are
    swept through them and nested in the whole muscle; the report adds the cleaning counts, how closely the
    solids' w lines follow the tracts and the architecture from solids and from tracts.
    """
    import json

    from ._atomic import atomic_write_text
    from ._document import save
    from ._reconstruct import reconstruction_muscle

    fibres = args.tracts or args.bundles
    if args.tract_groups and not fibres:
        raise _Usage("PARAMETER_INVALID", "--tract-groups needs --tracts or --bundles")
    if args.tracts and args.bundles:
        raise _Usage("PARAMETER_INVALID", "--tracts and --bundles: give one of them")
    inputs = [x for x in (args.mesh, fibres, args.tract_groups) if x]
    for x in inputs:
        _existing(x)
    _not_an_input(args.output, *inputs)
    if args.report:
        _not_an_input(args.report, *inputs, args.output, option="--report")
    if args.fibre_shape and min(args.fibre_shape) < 4:
        raise _Usage("PARAMETER_INVALID", f"--fibre-shape {' '.join(map(str, args.fibre_shape))}: need at least 4 "
                                          "control points per direction (cubic)")
    if args.tolerance is not None and args.shape:
        raise _Usage("PARAMETER_INVALID", "--tolerance and --shape: give one (a tolerance chooses the lattice)")
    for opt, val in (("--min-tract-length", args.min_tract_length), ("--max-turn", args.max_turn),
                     ("--tolerance", 1.0 if args.tolerance is None else args.tolerance)):
        if not np.isfinite(val) or val <= 0:
            raise _Usage("PARAMETER_INVALID", f"{opt} {val:g}: need a positive number")
    progress = _progress()
    tracts = groups = None
    if fibres:   # read the tracts (and their groups) before the whole muscle's fit: bad input fails at once
        from ._fibre_solids import read_tract_groups
        from ._tracts import read_tracts

        tracts = read_tracts(fibres, check_units=not args.bundles)
        groups = read_tract_groups(args.tract_groups) if args.tract_groups else None

    frame = {"description": args.frame or "the source mesh's frame (mm), unchanged"}
    if args.frame_axes:
        frame["axes"] = args.frame_axes
        frame["handedness"] = "right"
    from ._branches import BranchedReconstruction, branched_muscle, reconstruct_muscle

    policy = args.multi_loop
    if fibres and policy == "branch":   # fibre-aligned solids are nested in one whole muscle
        policy = "largest"
        progress("contours: with --tracts/--bundles the fibre-aligned solids are nested in one whole muscle: "
                 "--multi-loop branch acts as largest")
    rec = reconstruct_muscle(args.mesh, spacing=args.spacing, axis=args.axis,
                             shape=tuple(args.shape) if args.shape else None, degree=tuple(args.degree),
                             tolerance=args.tolerance, multi_loop=policy, origin=args.origin, frame=frame,
                             progress=progress)
    name = args.name or Path(args.mesh).name.split(".")[0]
    if isinstance(rec, BranchedReconstruction):
        muscle = branched_muscle(rec, source_path=args.mesh, name=name, side=args.side, species=args.species,
                                 license=args.license, attribution=args.attribution, frame=frame)
        out = save(muscle, args.output)
        progress(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB): {len(rec.parts)} solids joined by "
                 f"{len(rec.links)} links (format 1.1)")
        if args.report:
            atomic_write_text(args.report, json.dumps(rec.report, indent=2) + "\n")
            progress(f"wrote {args.report}")
        return 0
    muscle = reconstruction_muscle(rec, source_path=args.mesh, name=name, side=args.side, species=args.species,
                                   license=args.license, attribution=args.attribution, frame=frame)
    if fibres:
        from ._fibre_solids import add_fibre_solids, reconstruct_tracts
        from ._reconstruct import sha256_of

        clean = {"min_length_mm": args.min_tract_length, "max_turn_deg": args.max_turn,
                 "extrapolate": not args.no_extrapolate}
        if args.bundles:   # digitised bundles are measured points, not noisy tracking: no turn or outlier limits
            clean.update(max_turn_deg=180.0, max_deviation_deg=180.0)
        solids, trep = reconstruct_tracts(rec.solid, rec.mesh, tracts, groups=groups,
                                          shape=tuple(args.fibre_shape) if args.fibre_shape else None,
                                          clean=clean, progress=progress)
        add_fibre_solids(muscle, solids)
        rec.report["tracts"] = trep
        muscle.solids["whole"].fit_report = rec.report
        kind = "bundles" if args.bundles else "tractography"
        assert muscle.provenance is not None   # reconstruction_muscle always writes it
        muscle.provenance.setdefault("sources", []).append(
            {"name": Path(fibres).name, "kind": args.fibres_kind, "sha256": sha256_of(fibres)})
        muscle.provenance["notes"] += (f" Fibre-aligned solids ({', '.join(s.id for s in solids)}) swept through the "
                                       f"{kind} in {Path(fibres).name} ({trep['cleaning']['kept']} of "
                                       f"{trep['cleaning']['read']} kept by cleaning), nested in the whole muscle.")
        if args.fibres_kind != "real":
            muscle.provenance.setdefault("modelled", []).append(f"the {kind} are {args.fibres_kind}, not measured")
    out = save(muscle, args.output)
    progress(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB)")
    if args.report:
        atomic_write_text(args.report, json.dumps(rec.report, indent=2) + "\n")
        progress(f"wrote {args.report}")
    return 0


def _frame_axes(text: str) -> dict:
    from ._frames import DIRECTIONS
    out = {}
    for part in text.split(","):
        key, _, val = part.partition("=")
        if key.strip() not in ("x", "y", "z") or val.strip() not in DIRECTIONS:
            raise argparse.ArgumentTypeError(f"got {part!r}; need AXIS=DIR with AXIS x, y or z and DIR one of "
                                             f"{', '.join(DIRECTIONS)}")
        out[key.strip()] = val.strip()
    if sorted(out) != ["x", "y", "z"]:
        raise argparse.ArgumentTypeError(f"got axes {', '.join(sorted(out)) or 'none'}; need x, y and z")
    return out


def _cmd_architecture(args: argparse.Namespace) -> int:
    """Fibre architecture of a muscle document: per solid and fibre group, volume, fibre length, pennation, PCSA."""
    import json

    from ._fibres import architecture, architecture_markdown

    muscle = _load_muscle(args.file)
    arch = architecture(muscle, n_fibres=args.fibres)
    if args.json:
        print(json.dumps(arch, indent=2))
        return 0
    print(f"{args.file}: {len(muscle.solids)} solids, {args.fibres} fibres each, seeded by area on w = 0")
    print("\nfibre groups\n")
    print(architecture_markdown(arch, kind="groups"))
    for g, a in arch["groups"].items():     # linked parts: fibres followed through the joins
        if "linked" in a:
            print(f"\n{g}: fibres start in {', '.join(a['linked']['fibres_start_in'])} and run on through the joins "
                  f"of {len(a['linked']['parts'])} linked parts; {a['fibres_ending_at_the_join']} end at a join "
                  f"(outside every part there), {a['fibres_moved_onto_a_joined_cap']} went on from just outside "
                  "a joined cap")
    print("\nsolids\n")
    print(architecture_markdown(arch, kind="solids"))
    for sid, rec in muscle.solids.items():   # fibre-aligned solids: the same measures taken on their tracts
        tracts = (rec.fit_report or {}).get("tracts")
        if not isinstance(tracts, dict) or not isinstance(tracts.get("architecture"), dict):
            continue
        rows = tracts["architecture"].get("from_tracts", {})
        print(f"\nmeasured on the cleaned tracts (fit report of {sid!r}; lengths of cubic fits, pennation of the "
              "chords against the muscle's line of action)\n")
        print("| solid | tracts | fascicle length (mm) | pennation, line of action (deg) | attachment angle at origin "
              "(deg) | PCSA (cm^2) |\n| --- | --- | --- | --- | --- | --- |")
        for fid, a in rows.items():
            try:
                att = a.get("attachment_angle_deg", {}).get("origin", {}).get("mean")
                print(f"| {fid} | {a['tracts']} | {a['fascicle_length_mm']['mean']:.1f} +/- "
                      f"{a['fascicle_length_mm']['sd']:.1f} | {a['pennation_line_of_action_deg']['mean']:.1f} | "
                      f"{'-' if att is None else f'{att:.1f}'} | {a['pcsa_mm2']['with_pennation'] / 100:.1f} |")
            except (KeyError, TypeError, AttributeError):
                print(f"| {fid} | (report not readable) | | | | |")
    return 0


# which export options apply to which formats (a given option that does not apply is a usage error)
_EXPORT_OPTIONS = {
    "--solids": ("obj", "stl", "ply", "glb", "vtu", "msh", "inp", "feb", "exr", "usd-tetmesh"),
    "--resolution": ("obj", "stl", "ply", "glb", "vtu", "msh", "inp", "feb", "exr", "usd-tetmesh"),
    "--kind": ("vtu", "msh", "inp", "feb"),
    "--volume-tolerance": ("vtu", "msh", "inp", "feb", "usd-tetmesh"),
    "--mtu-length": ("osim", "mjcf"),
    "--actuators": ("osim", "mjcf"),
    "--into": ("osim",),
    "--origin-body": ("osim",),
    "--insertion-body": ("osim",),
}
_EXPORT_OPTION_DEFAULTS = {"--solids": ("solids", None), "--resolution": ("resolution", None),
                           "--kind": ("kind", "hex"), "--volume-tolerance": ("volume_tolerance", None),
                           "--mtu-length": ("mtu_length", None),
                           "--actuators": ("actuators", "groups"), "--into": ("into", None),
                           "--origin-body": ("origin_body", "shank"), "--insertion-body": ("insertion_body", "foot")}


def _cmd_export(args: argparse.Namespace) -> int:
    """Export a muscle document: boundary meshes (obj stl ply glb), FE meshes with fibres (vtu msh inp),
    FEBio (feb), OpenSim (osim), MuJoCo (mjcf), EXR bakes (exr), USD (usd, usd-tetmesh).

    By default the whole muscle is one body (volumetric formats: its elements carry the fibre group and
    direction of the compartment holding them); --solids exports the named solids as separate bodies.
    The output's suffix must agree with --to."""
    from ._export import check_suffix, export
    from ._volmesh import check_volume_tolerance

    _existing(args.file)
    _not_an_input(args.output, args.file, getattr(args, "into", None))
    try:
        check_suffix(args.to, args.output)
    except MyosolidError as exc:
        print(f"myosolid: error [{exc.code}]: {exc.args[0]}", file=sys.stderr)
        return 2
    given = {opt: getattr(args, attr) != default for opt, (attr, default) in _EXPORT_OPTION_DEFAULTS.items()}
    for opt, formats in _EXPORT_OPTIONS.items():
        if given[opt] and args.to not in formats:
            print(f"myosolid: error [PARAMETER_INVALID]: {opt} does not apply to --to {args.to} (it applies to "
                  f"{', '.join(formats)})", file=sys.stderr)
            return 2
    if (given["--origin-body"] or given["--insertion-body"]) and not args.into:
        print("myosolid: error [PARAMETER_INVALID]: --origin-body and --insertion-body name bodies of the model given "
              "with --into", file=sys.stderr)
        return 2
    if args.volume_tolerance is not None:
        try:
            check_volume_tolerance(args.volume_tolerance)
        except ParameterError as exc:
            print(f"myosolid: error [{exc.code}]: --volume-tolerance {exc.args[0].split(': ', 1)[1]}",
                  file=sys.stderr)
            return 2
    solids = None
    if args.solids is not None:
        solids = [s.strip() for s in args.solids.split(",")]
        if not all(solids) or len(set(solids)) != len(solids):
            print(f"myosolid: error [PARAMETER_INVALID]: --solids {args.solids!r}: need distinct solid ids, separated "
                  "by commas", file=sys.stderr)
            return 2
    muscle = _load_muscle(args.file)
    kw: dict = {}
    if args.to in ("vtu", "msh", "inp", "feb"):
        kw["kind"] = args.kind
    if args.resolution:
        kw["resolution"] = tuple(args.resolution)
    if args.volume_tolerance is not None:
        kw["volume_tolerance"] = args.volume_tolerance
    if solids is not None:
        kw["solids"] = solids
    if args.to in ("osim", "mjcf"):
        kw["mtu_length_m"] = args.mtu_length
        kw["actuators"] = args.actuators
        if args.into:
            kw.update(into=args.into, origin_body=args.origin_body, insertion_body=args.insertion_body)
    try:
        out = export(muscle, args.to, args.output, **kw)
    except OSError as exc:  # writing, not reading: name the output the user gave
        print(f"myosolid: error [FILE_UNWRITABLE]: {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    for line in out.summary:
        print(f"  {line}")
    print(f"wrote {out.path}")
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    """Import a USD file written by Myosolid back into a .myosolid.json document (lossless): the rest pose, or
    with --time the pose at one time code of a deformation sequence (myosolid animate writes one per frame)."""
    from ._document import save
    from ._usd import import_usd, register, time_samples

    _existing(args.file)
    _not_an_input(args.output, args.file)
    if args.time is not None and not math.isfinite(args.time):
        raise _Usage("PARAMETER_INVALID", f"--time: got {args.time}; need a finite time code")
    register()
    times = time_samples(args.file)
    if args.time is not None and times and not times[0] <= args.time <= times[-1]:
        raise _Usage("PARAMETER_INVALID", f"--time {args.time:g}: the stage's time samples run from {times[0]:g} "
                                          f"to {times[-1]:g}")
    muscle = import_usd(args.file, time=args.time)
    out = save(muscle, args.output)
    if args.time is None and times:
        print(f"the stage holds a deformation sequence ({len(times)} time samples, {times[0]:g} to {times[-1]:g}); "
              "imported the rest pose (--time T imports the pose at T)")
    print(f"wrote {out}" + (f" (the pose at time {args.time:g})" if args.time is not None else ""))
    return 0


_ANIMATE_LODS = {"low": (2, 24, 24), "medium": (4, 48, 64), "high": (8, 96, 128)}


def _cmd_animate(args: argparse.Namespace) -> int:
    """Animate a muscle document: hold its origin, pull its insertion along the line of action, let the
    viscoelastic network settle the samples with the volume kept and the nested compartments carried, and write
    a time-sampled USD stage (one time sample per frame) to watch in any USD viewer. Prints progress, then per
    run the largest volume error, the drift of the held samples, the frames whose solid folds and the speed."""
    from ._animation import Animation
    from ._usd import export_usd

    _existing(args.file)
    _not_an_input(args.output, args.file)
    checks = [("--steps", args.steps, 1 <= args.steps <= 100_000, "an integer in [1, 100000]"),
              ("--pull-insertion", args.pull_insertion, math.isfinite(args.pull_insertion)
               and abs(args.pull_insertion) <= 1000.0, "a finite distance within 1000 mm"),
              ("--dt", args.dt, math.isfinite(args.dt) and 0.0 < args.dt <= 1.0, "a time step in (0, 1] s"),
              ("--stiffness", args.stiffness, math.isfinite(args.stiffness) and args.stiffness > 0, "> 0"),
              ("--damping", args.damping, math.isfinite(args.damping) and args.damping >= 0, ">= 0"),
              ("--ramp", args.ramp, args.ramp is None or 1 <= args.ramp <= args.steps, "in [1, --steps]")]
    for opt, got, ok, need in checks:
        if not ok:
            print(f"myosolid: error [PARAMETER_INVALID]: {opt}: got {got}; need {need}", file=sys.stderr)
            return 2
    if Path(args.output).suffix.lower() not in (".usd", ".usda", ".usdc"):
        print(f"myosolid: error [USD_EXTENSION]: {args.output}: need a .usda, .usdc or .usd file name", file=sys.stderr)
        return 2
    if Path(args.output).is_dir():
        raise _Usage("FILE_UNWRITABLE", f"-o {args.output}: is a folder; name the stage to write")
    say = _progress()
    muscle = _load_muscle(args.file)
    if args.solid is not None:
        nested = {link.child: link.parent for link in muscle.nesting}
        if args.solid not in muscle.solids:
            raise _Usage("PARAMETER_INVALID", f"--solid {args.solid}: no such solid (the document has "
                                              f"{', '.join(muscle.solids)})")
        if args.solid in nested:
            raise _Usage("PARAMETER_INVALID", f"--solid {args.solid}: it is nested in {nested[args.solid]}, which "
                                              "carries it; animate a solid that is not nested")
    anim = Animation(muscle, solid_id=args.solid, stiffness=args.stiffness, damping=args.damping, dt=args.dt,
                     nested=not args.no_nested)
    say(f"animating {anim.solid_id} ({anim.network.n_nodes} network nodes, {len(anim.network.units)} units, "
        f"{len(anim.nesting.carried) if anim.nesting is not None else 0} solids carried with it) for {args.steps} "
        f"frames of {args.dt:g} s")
    anim.pull_insertion(args.pull_insertion, steps=args.ramp or args.steps)
    frames = anim.run(args.steps, progress=say)
    compute = sum(sum(f.timings_ms.values()) for f in frames) / 1e3
    folded = [f.index for f in frames if f.folded]
    say(f"{len(frames)} frames in {compute:.2f} s of computation ({len(frames) / compute:.0f} frames/s); largest "
        f"volume error {max(f.volume_error for f in frames):.1e}, held samples moved by at most "
        f"{max(f.fixed_drift_mm for f in frames):.1e} mm, "
        + (f"the solid folds in {len(folded)} frames (first: {folded[0]})" if folded else "no frame folds"))
    sequence = {float(f.index): f.solids for f in frames}
    out = export_usd(muscle, args.output, sequence=sequence, lods={args.lod: _ANIMATE_LODS[args.lod]},
                     frames_per_second=1.0 / args.dt, progress=say)
    say(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB; time codes 1 to {len(frames)}, {1.0 / args.dt:g} per second)")
    return 1 if folded and args.fail_on_fold else 0


def _cmd_catalogue(args: argparse.Namespace) -> int:
    """Rebuild the soleus catalogue (muscles/) from the bundled source meshes, entry by entry."""
    from ._catalogue import build_catalogue

    progress = _progress()

    index = build_catalogue(Path(args.out) if args.out else None, only=args.only, progress=progress)
    print(f"built {len(index['entries'])} entries"
          + (f", refused {len(index['refused'])}: " + ", ".join(f"{r['id']} [{r['code']}]" for r in index["refused"])
             if index["refused"] else ""))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="myosolid",
        description="Myosolid: deformable muscle models built from B-spline solids (units: mm).")
    from ._version import __version__
    parser.add_argument("--version", action="version", version=f"myosolid {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("demo", help="reconstruct the bundled soleus, deform it, write files; print what was done",
                       description=_cmd_demo.__doc__)
    p.add_argument("-o", "--output", default="build/demo", help="folder for the meshes (default: build/demo)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("validate", help="validate muscle documents (files or folders)",
                       description=_cmd_validate.__doc__)
    p.add_argument("paths", nargs="+", metavar="PATH", help="*.myosolid.json files or folders (searched recursively)")
    p.add_argument("--format", choices=("text", "json", "junit", "sarif"), default="text",
                   help="report format (default: text)")
    p.add_argument("--strict", action="store_true", help="apply the strict profile and fail on warnings")
    p.add_argument("--certify", type=_certify_mode, default="auto", metavar="{auto,all,none,auto:N}",
                   help="det J certificate: within the default work budget of 6,000,000 nodes per solid and "
                        "12,000,000 per document (auto), within N per solid and 2N per document (auto:N), always "
                        "(all) or never (none)")
    p.add_argument("--max-issues", type=int, default=100, help="most issues listed per file (counts stay exact)")
    p.add_argument("-o", "--output", help="write the report to this file (a text summary still goes to stdout)")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("reconstruct", help="fit a solid to a closed surface mesh (axial contours), and fibre-aligned "
                                           "solids to tracts",
                       description=_cmd_reconstruct.__doc__)
    p.add_argument("mesh", help="closed surface mesh in mm (.stl, .obj, .ply, optionally .xz or .gz)")
    p.add_argument("--spacing", type=float, required=True, metavar="MM", help="contour spacing in mm")
    p.add_argument("--axis", choices=("x", "y", "z"), default="z", help="slice axis (default z)")
    p.add_argument("--shape", type=int, nargs=3, metavar=("NU", "NV", "NW"),
                   help="a fixed lattice with uniform knots (default: chosen by --tolerance)")
    p.add_argument("--tolerance", type=float, metavar="MM",
                   help="p95 two-sided surface distance to meet, mean a third of it (default 0.3): chooses the "
                        "points a ring and inserts contour planes (w knots) where the error is; the fit report "
                        "says what was chosen")
    p.add_argument("--degree", type=int, nargs=3, metavar=("DU", "DV", "DW"), default=[2, 3, 3],
                   help="degrees (default 2 3 3)")
    p.add_argument("--multi-loop", choices=("branch", "largest", "refuse"), default="branch",
                   help="a plane cutting several loops: branch (default) fits one solid for each part where "
                        "the sections split (a trunk and its branches, which may split again or merge back "
                        "around a hole), joined at common points (a format 1.1 "
                        "document with links; --shape is then refused, and with --tracts/--bundles branch acts "
                        "as largest), loops under a tenth of their level's largest dropped as fragments; "
                        "largest keeps the largest loop (reported); refuse refuses")
    p.add_argument("-o", "--output", required=True, help="the .myosolid.json document to write")
    p.add_argument("--report", help="also write the fit report (JSON) here")
    p.add_argument("--name", help="muscle name (default: the mesh file's stem)")
    p.add_argument("--side", choices=("left", "right", "none"), help="body side")
    p.add_argument("--species", help='species, e.g. "Homo sapiens"')
    p.add_argument("--license", help="SPDX licence of the source data (goes into provenance)")
    p.add_argument("--attribution", help="credit line the source's licence asks for")
    p.add_argument("--frame", help="the coordinate frame in words (default: the mesh's frame)")
    p.add_argument("--frame-axes", type=_frame_axes, metavar="x=DIR,y=DIR,z=DIR",
                   help="anatomical direction of +x, +y, +z, e.g. x=left,y=anterior,z=inferior (DIR: left right "
                        "anterior posterior superior inferior medial lateral unknown)")
    p.add_argument("--origin", choices=("auto", "proximal", "distal", "low", "high"), default="auto",
                   help="which end is the origin (w = 0): proximal/distal need --frame-axes naming the slice axis "
                        "superior or inferior; low/high name the end of the slice axis; auto (default) is proximal "
                        "with such a frame, else low")
    p.add_argument("--tracts", metavar="FILE",
                   help="tractography (.trk, .tck, .vtk, .vtp, MuscleDTI .mat, or CSV tract,x,y,z[,group][,index]) "
                        "in the mesh's frame, mm: cleaned against the mesh and swept into fibre-aligned solids nested "
                        "in the whole muscle")
    p.add_argument("--bundles", metavar="FILE.csv",
                   help="digitised fibre bundles (CSV bundle,x,y,z[,group][,index]: start, any intermediate and end "
                        "points, any depth), mm, swept like --tracts (no step, turn or outlier limits)")
    p.add_argument("--tract-groups", metavar="FILE.csv",
                   help="CSV tract,group: the fibre group of each tract by name (default: the file's own groups)")
    p.add_argument("--fibre-shape", type=int, nargs=3, metavar=("NU", "NV", "NW"),
                   help="lattice of each fibre-aligned solid (default from the tract count and fibre length)")
    p.add_argument("--min-tract-length", type=float, default=10.0, metavar="MM",
                   help="drop tracts shorter than this inside the muscle (default 10)")
    p.add_argument("--max-turn", type=float, default=30.0, metavar="DEG",
                   help="drop tracts turning more than this between successive 5 mm chords (default 30)")
    p.add_argument("--no-extrapolate", action="store_true",
                   help="do not extend tract ends to the muscle surface")
    p.add_argument("--fibres-kind", choices=("real", "synthetic", "modelled"), default="real",
                   help="provenance of the tracts or bundles (default real)")
    p.set_defaults(func=_cmd_reconstruct)

    p = sub.add_parser("architecture", help="fibre lengths, pennation and PCSA of a muscle document",
                       description=_cmd_architecture.__doc__)
    p.add_argument("file", help="a *.myosolid.json document (or a .usda/.usdc/.usd stage written by myosolid)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--fibres", type=_positive_int, default=2000, help="fibres per solid (default 2000)")
    p.set_defaults(func=_cmd_architecture)

    p = sub.add_parser("export", help="export a document (meshes, FE, simulators, images, USD)",
                       description=_cmd_export.__doc__)
    p.add_argument("file", help="a *.myosolid.json document (or a .usda/.usdc/.usd stage written by myosolid)")
    from ._export import EXPORT_FORMATS
    p.add_argument("--to", choices=EXPORT_FORMATS, required=True, help="target format")
    p.add_argument("-o", "--output", required=True, help="output file (its suffix must agree with --to)")
    p.add_argument("--solids", metavar="ID,...", help="export these solids as separate bodies instead of the whole "
                   "muscle (meshes, FE, EXR, usd-tetmesh)")
    p.add_argument("--resolution", type=int, nargs=3, metavar=("RU", "RV", "RW"),
                   help="cells (or segments) along u, v, w to start from (volumetric meshes refine, grading the grid "
                        "where elements invert, until positive and within --volume-tolerance of the exact volume)")
    p.add_argument("--kind", choices=("hex", "tet"), default="hex", help="volumetric cells (default hex)")
    p.add_argument("--volume-tolerance", type=float, metavar="FRACTION",
                   help="volumetric meshes: how far the mesh volume may be from the solid's exact volume (default "
                        "0.005, at most 0.1); a larger one gives a coarser mesh")
    p.add_argument("--mtu-length", type=float, metavar="M",
                   help="osim, mjcf: muscle-tendon length at the neutral ankle, in metres (default: the belly + "
                        "0.06 m); sets the tendon slack length")
    p.add_argument("--actuators", choices=("groups", "whole"), default="groups",
                   help="osim, mjcf: one actuator per fibre group (default) or one for the whole muscle")
    p.add_argument("--into", metavar="MODEL.osim", help="osim: add the muscle(s) to this model instead of the "
                   "minimal ankle model (the document's frame, in metres, is taken as the model's ground)")
    p.add_argument("--origin-body", default="shank", help="osim --into: body of the origin and via points")
    p.add_argument("--insertion-body", default="foot", help="osim --into: body of the heel (insertion) point")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("animate", help="pull a muscle's insertion and write the deformation as time-sampled USD",
                       description=_cmd_animate.__doc__)
    p.add_argument("file", help="a .myosolid.json document (or a .usda/.usdc/.usd stage written by myosolid)")
    p.add_argument("--pull-insertion", type=float, required=True, metavar="MM",
                   help="distance the insertion moves along the line of action (mm; negative shortens)")
    p.add_argument("--steps", type=int, default=100, help="frames to compute (default 100)")
    p.add_argument("--ramp", type=int, default=None, metavar="N",
                   help="frames over which the pull is applied, then held (default: all of them)")
    p.add_argument("--dt", type=float, default=0.01, help="time step, s (default 0.01)")
    p.add_argument("--stiffness", type=float, default=50.0,
                   help="spring stiffness of a unit of the median rest length, N/mm (default 50; shorter units "
                        "stiffer, so that all resist strain alike)")
    p.add_argument("--damping", type=float, default=0.5,
                   help="damper of a unit of the median rest length, N s/mm (default 0.5, scaled alike)")
    p.add_argument("--solid", default=None, help="the solid to animate (default: the largest root solid)")
    p.add_argument("--no-nested", action="store_true", help="do not carry the nested solids")
    p.add_argument("--fail-on-fold", action="store_true", help="exit 1 if any frame's solid folds")
    p.add_argument("--lod", choices=("low", "medium", "high"), default="low",
                   help="resolution of the time-sampled preview meshes (default low: 2 x 24 x 24 segments; high "
                        "makes files about 30 times larger)")
    p.add_argument("-o", "--output", required=True, help="the USD stage to write (.usdc, .usda or .usd)")
    p.set_defaults(func=_cmd_animate)

    p = sub.add_parser("import", help="import a Myosolid USD file as a JSON document", description=_cmd_import.__doc__)
    p.add_argument("file", help="a .usda/.usdc/.usd file written by myosolid export")
    p.add_argument("--time", type=float, default=None, metavar="T",
                   help="import the pose at time code T of a deformation sequence (default: the rest pose)")
    p.add_argument("-o", "--output", required=True, help="the .myosolid.json document to write (never implied)")
    p.set_defaults(func=_cmd_import)

    p = sub.add_parser("catalogue", help="rebuild the soleus catalogue", description=_cmd_catalogue.__doc__)
    csub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    b = csub.add_parser("build", help="rebuild every entry from the bundled sources",
                        description=_cmd_catalogue.__doc__)
    b.add_argument("--out", help="folder to write to (default: muscles/ of the checkout)")
    b.add_argument("--only", nargs="+", metavar="ID", help="rebuild only these entries (index.json untouched)")
    b.set_defaults(func=_cmd_catalogue)

    p = sub.add_parser("info", help="summarise a muscle document", description=_cmd_info.__doc__)
    p.add_argument("file", help="a *.myosolid.json document (or a .usda/.usdc/.usd stage written by myosolid)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("format", help="rewrite documents canonically (or --check)", description=_cmd_format.__doc__)
    p.add_argument("paths", nargs="+", metavar="PATH", help="*.myosolid.json files or folders")
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if any file is not canonical")
    p.set_defaults(func=_cmd_format)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        _existing(*(getattr(args, name) for name in ("file", "mesh") if getattr(args, name, None)))
        return int(args.func(args) or 0)
    except _Usage as exc:
        print(f"myosolid: error [{exc.code}]: {exc}", file=sys.stderr)
        return 2
    except MyosolidError as exc:
        print(f"myosolid: error [{exc.code}]: {exc.args[0]}", file=sys.stderr)
        return 1
    except OSError as exc:   # a missing file is a usage error (2); one that cannot be read, a failure (1)
        print(f"myosolid: error [FILE_UNREADABLE]: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2 if isinstance(exc, FileNotFoundError) else 1
    except KeyboardInterrupt:
        print("myosolid: interrupted", file=sys.stderr)
        return 2
    except Exception as exc:  # pragma: no cover - reported, never a traceback
        print(f"myosolid: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
