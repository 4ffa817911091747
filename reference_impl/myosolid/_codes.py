"""The registry of codes: validation codes, and the codes of errors the library and the command line raise.

Codes are stable UPPER_SNAKE strings: never renamed, never reused. A retired code
stays here with ``deprecated=True``. Each has a phase, a default severity, a
message template (``str.format`` fields filled from the issue's ``args``) and the
anchor of its rule in ``spec/1.1/format.md``. The spec's code table is generated
from this registry (``spec/generate.py``) and a test keeps it fresh.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Code", "CODES", "SEVERITIES", "PHASES", "VALIDATION_PHASES", "RAISED_PHASES"]

SEVERITIES = ("error", "warning", "info", "hint")
# Validation phases: codes of issues in a validation report. Raised phases: codes of errors that are raised
# (``MyosolidError.code``: "library", the Python API) or printed by the command line ("cli": usage errors);
# they never appear in a report, and their template describes the error in general (the raise site writes the
# concrete message). Some validation codes are raised by the library too (``KNOT_COUNT``, ``LATTICE_SHAPE``...).
VALIDATION_PHASES = ("read", "version", "schema", "semantic", "strict", "usd")
RAISED_PHASES = ("library", "cli")
PHASES = VALIDATION_PHASES + RAISED_PHASES


@dataclass(frozen=True)
class Code:
    code: str
    phase: str
    severity: str
    template: str
    anchor: str
    deprecated: bool = False


_ENTRIES = [
    # read: bytes to JSON
    Code("FILE_UNREADABLE", "read", "error", "the file could not be read: {reason}", "reading"),
    Code("DOCUMENT_TOO_LARGE", "read", "error", "the document is {size} bytes; the limit is {limit}", "limits"),
    Code("JSON_PARSE_ERROR", "read", "error", "not valid JSON: {reason} (line {line}, column {column})", "reading"),
    Code("JSON_DUPLICATE_KEY", "read", "error", "the key \"{key}\" appears twice in one object", "reading"),
    Code("JSON_NON_FINITE", "read", "error", "the value {token} is not a JSON number; NaN and infinity are not allowed",
         "reading"),
    Code("DOCUMENT_TOO_DEEP", "read", "error", "arrays and objects nest {depth} deep; the limit is {limit}", "limits"),
    Code("NUMBER_TOO_LONG", "read", "error", "a number has {digits} digits; the limit is {limit}", "limits"),
    Code("LIST_TOO_LONG", "read", "error", "the array holds {size} items; the limit is {limit}", "limits"),
    Code("STRING_NOT_UNICODE", "read", "error", "the text holds a lone surrogate ({char}): not Unicode", "reading"),
    Code("JSON_NOT_OBJECT", "read", "error", "the document must be a JSON object; got {got}", "reading"),
    # version and extensions
    Code("FORMAT_UNKNOWN", "version", "error", "\"format\" is {got!r}; need \"myosolid\"", "versioning"),
    Code("VERSION_INVALID", "version", "error", "\"{member}\" is {got!r}; need MAJOR.MINOR, e.g. \"1.0\"",
         "versioning"),
    Code("VERSION_MAJOR_UNSUPPORTED", "version", "error",
         "format version {got} has major version {major}; this reader implements {supported}", "versioning"),
    Code("VERSION_MINOR_NEWER", "version", "warning",
         "format version {got} is newer than {supported}; members this reader does not know are ignored",
         "versioning"),
    Code("MIN_READER_VERSION_UNMET", "version", "error",
         "the document needs a reader of version {needed} or newer; this reader implements {supported}",
         "versioning"),
    Code("EXTENSION_REQUIRED_UNKNOWN", "version", "error",
         "the document requires the extension {name}, which this reader does not implement", "extensions"),
    Code("EXTENSION_REQUIRED_NOT_USED", "version", "error",
         "the extension {name} is required but not listed in extensions_used", "extensions"),
    Code("EXTENSION_USED_UNKNOWN", "version", "info",
         "the document uses the extension {name}, which this reader ignores", "extensions"),
    # schema
    Code("SCHEMA_REQUIRED_MISSING", "schema", "error", "the member \"{member}\" is required here", "fields"),
    Code("SCHEMA_TYPE", "schema", "error", "got {got}; need {need}", "fields"),
    Code("SCHEMA_ENUM", "schema", "error", "got {got}; need one of {choices}", "fields"),
    Code("SCHEMA_CONST", "schema", "error", "got {got}; need {need}", "fields"),
    Code("SCHEMA_PATTERN", "schema", "error", "got {got}; need a string matching {pattern}", "fields"),
    Code("SCHEMA_RANGE", "schema", "error", "got {got}; need {need}", "fields"),
    Code("SCHEMA_LENGTH", "schema", "error", "got {got} items; need {need}", "fields"),
    Code("SCHEMA_UNIQUE", "schema", "error", "the items must be unique", "fields"),
    Code("SCHEMA_UNKNOWN_MEMBER", "schema", "warning",
         "the member \"{member}\" is not part of format 1.1 and is ignored", "unknown-members"),
    Code("SCHEMA_OTHER", "schema", "error", "{reason}", "fields"),
    # semantic: what the schema cannot say
    Code("ARRAY_DATA_LENGTH", "semantic", "error", "shape {shape} holds {need} values; data has {got}", "arrays"),
    Code("ARRAY_SHAPE", "semantic", "error", "shape {got}; need {need}", "arrays"),
    Code("ARRAY_TOO_LARGE", "semantic", "error", "shape {shape} holds {size} values; the limit is {limit}", "limits"),
    Code("COORDINATE_TOO_LARGE", "semantic", "error",
         "{count} coordinates exceed {limit:g} mm in magnitude (first: {value:g}); coordinates are millimetres",
         "limits"),
    Code("SOLID_ID_DUPLICATE", "semantic", "error", "the solid id \"{id}\" is already used by solid {first}",
         "solid-ids"),
    Code("TOPOLOGY_PERIODIC", "semantic", "error",
         "topology {topology} needs periodic flags {need}; got {got}", "topology"),
    Code("KNOT_COUNT", "semantic", "error", "{message}", "knots-count"),
    Code("KNOT_DECREASING", "semantic", "error", "{message}", "knots-order"),
    Code("KNOT_MULTIPLICITY", "semantic", "error", "{message}", "knots-multiplicity"),
    Code("KNOT_DOMAIN_EMPTY", "semantic", "error", "{message}", "knots-count"),
    Code("LATTICE_SHAPE", "semantic", "error", "{message}", "lattice"),
    Code("AXIS_NOT_COLLAPSED", "semantic", "error",
         "topology cylinder: the u = 0 layer must be one point per w index; w index {k} spreads over {spread:.3g} mm",
         "collapsed-axis"),
    Code("AXIS_NOT_CLAMPED", "semantic", "error",
         "topology cylinder: u must be clamped at 0 so that the axis is the u = 0 layer", "collapsed-axis"),
    Code("SAMPLES_COUNT", "semantic", "error",
         "{got} sample parameters for {need} control points; need one sample per control point", "samples"),
    Code("SAMPLES_POINTS_COUNT", "semantic", "error",
         "{points} sample points for {params} sample parameters; need the same number", "samples"),
    Code("SAMPLE_OUT_OF_DOMAIN", "semantic", "error",
         "{count} sample parameters lie outside [0, 1]^3 (first: index {first}, {value})", "samples"),
    Code("SAMPLE_RESIDUAL", "semantic", "warning",
         "the solid misses its sample points by up to {residual:.3g} mm ({relative:.2g} of its size)", "samples"),
    Code("SAMPLES_AXIS_SPLIT", "semantic", "warning",
         "topology cylinder: the {n_v} axis samples of w index {k} are one point stored {n_v} times, but lie up "
         "to {spread:.3g} mm ({relative:.2g} of the samples' extent) from the first; a refit uses their mean: "
         "move every copy together", "axis-samples"),
    Code("JACOBIAN_FOLDED", "semantic", "error",
         "the solid folds: det J = {value:.3g} (relative to its mean) at (u, v, w) = {where}", "jacobian"),
    Code("JACOBIAN_NEGATIVE", "semantic", "error",
         "det J < 0 on the whole solid (signed volume {volume:.6g} mm^3): the parameterisation is left-handed, as in "
         "a mirror image; reverse v (or u) to make it right-handed", "jacobian"),
    Code("JACOBIAN_UNDECIDED", "semantic", "warning",
         "det J > 0 could not be proven (lower bound {bound:.3g}); smallest sample {value:.3g} at {where}",
         "jacobian"),
    Code("JACOBIAN_NOT_CERTIFIED", "semantic", "info",
         "det J was sampled at {samples} points (smallest {value:.3g} of the mean), not certified: the lattice "
         "needs {nodes} certificate nodes, over the budget ({budget}); validate with --certify all to prove it",
         "jacobian"),
    Code("INTERNAL_CHECK_ERROR", "semantic", "error", "a check could not run: {reason}", "reports"),
    Code("FIBRE_GROUP_UNKNOWN", "semantic", "warning",
         "the fibre group \"{group}\" is not defined by the format (known: {known})", "fibre-groups"),
    Code("NESTING_TARGET_MISSING", "semantic", "error", "the nesting {role} \"{id}\" names no solid", "nesting"),
    Code("NESTING_SELF", "semantic", "error", "the solid \"{id}\" is nested in itself", "nesting"),
    Code("NESTING_MULTIPLE_PARENTS", "semantic", "error",
         "the solid \"{id}\" is nested in both \"{first}\" and \"{second}\"; a child has one parent", "nesting"),
    Code("NESTING_CYCLE", "semantic", "error", "nesting links form a cycle: {cycle}", "nesting"),
    Code("LINK_TARGET_MISSING", "semantic", "error", "the link's solid {role} \"{id}\" names no solid", "links"),
    Code("LINK_SELF", "semantic", "error", "the solid \"{id}\" is linked to itself", "links"),
    Code("LINK_SHAPE", "semantic", "error",
         "link parameters have shapes {a} and {b}; need two arrays of shape [P, 3] with the same P >= 1", "links"),
    Code("LINK_OUT_OF_DOMAIN", "semantic", "error",
         "{count} link parameters lie outside [0, 1]^3, the first {value}", "links"),
    Code("LINK_GAP", "semantic", "error",
         "the linked solids \"{a}\" and \"{b}\" are {gap:.3g} mm apart at common point {index}; they must coincide "
         "(within {limit:g} mm)", "links"),
    Code("LINK_DUPLICATE", "semantic", "error",
         "the solids \"{a}\" and \"{b}\" are linked twice (first by link {first}); one link joins two solids",
         "links"),
    Code("LINK_NOT_SAMPLES", "semantic", "error",
         "{count} of the link's b_parameters are not sample parameters of \"{b}\" (its samples.parameters); "
         "the common points must be samples of b so that b can follow a by its refit", "links"),
    Code("LINKS_VERSION", "version", "warning",
         "the document has links, which format 1.1 added, but says format_version {got} and min_reader_version "
         "{min}: a 1.0 reader would ignore them; write 1.1 for both", "links"),
    Code("NESTING_SHAPE", "semantic", "error", "nesting parameters have shape {got}; need {need}", "nesting"),
    Code("NESTING_OUT_OF_DOMAIN", "semantic", "error",
         "{count} nested parameters lie outside the parent's domain [0, 1]^3 (first: {value})", "nesting"),
    Code("NESTING_AXIS_SPLIT", "semantic", "warning",
         "the child \"{child}\" is a cylinder: the {n_v} rows of its w index {k} should locate one point of "
         "\"{parent}\", but locate points up to {spread:.3g} mm ({relative:.2g} of their extent) from the first; "
         "the child's refit uses their mean", "nesting"),
    # anatomy: orientation, compartments, architecture reports (checked by _anatomy)
    Code("ORIGIN_SENSE", "semantic", "error",
         "the origin (w = 0) of solid \"{id}\" lies {distance:.1f} mm {where} its insertion (w = 1) along the frame's "
         "superior axis, but muscle.origin is {origin}: reverse w (and v, to stay right-handed)", "orientation"),
    Code("FIBRES_AGAINST_PARENT", "semantic", "error",
         "the fibres of solid \"{id}\" run {angle:.0f} deg against the line of action of \"{parent}\" (more than 90): "
         "w = 0 must be the origin side", "orientation"),
    Code("COMPARTMENTS_VOLUME", "semantic", "error",
         "the {count} fibre-carrying solids nested in \"{id}\" hold {ratio:.3f} of its exact volume; compartments "
         "partition their muscle (within 1 %)", "compartments"),
    Code("COMPARTMENTS_GAP", "semantic", "error",
         "the compartments of \"{id}\" cover {coverage:.1%} of its volume ({points} points); need at least {need:.0%}",
         "compartments"),
    Code("COMPARTMENTS_OVERLAP", "semantic", "error",
         "the compartments of \"{id}\" overlap in {overlap:.1%} of its volume ({points} points); the limit is "
         "{limit:.1%}", "compartments"),
    Code("ARCHITECTURE_INVALID", "semantic", "error", "the architecture report of solid \"{id}\" is impossible: "
         "{reason}", "architecture-report"),
    Code("ARCHITECTURE_MISMATCH", "semantic", "error",
         "the architecture report of solid \"{id}\" says {field} = {stored:.10g}; recomputed: {computed:.10g}",
         "architecture-report"),
    # strict profile (SHOULD rules)
    Code("STRICT_MISSING", "strict", "warning", "the member \"{member}\" should be given ({why})", "strict-profile"),
    Code("LICENSE_UNKNOWN", "strict", "warning",
         "the licence \"{license}\" is not an SPDX identifier this validator knows", "strict-profile"),
    # USD stages
    Code("USD_UNREADABLE", "usd", "error", "not a USD file that can be read: {reason}", "usd"),
    Code("USD_COMPOSITION_REFUSED", "usd", "error",
         "composition arcs (sublayers, references, payloads, inherits, specializes) are refused in a muscle file: "
         "{reason}", "usd"),
    Code("USD_ASSET_OUTSIDE", "usd", "error", "an asset path reaches outside the document's folder: {reason}", "usd"),
    Code("USD_NOT_MYOSOLID", "usd", "error", "the stage holds no Myosolid muscle: {reason}", "usd"),
    Code("USD_VALIDATOR", "usd", "error", "USD validator {validator}: {message}", "usd"),
    Code("USD_VALIDATOR_WARNING", "usd", "warning", "USD validator {validator}: {message}", "usd"),
    Code("USD_SCHEMA_CHECK", "usd", "error", "{validator} ({check}): {message}", "usd"),
    # report
    Code("REPORT_TRUNCATED", "read", "info",
         "{left_out} more issues were left out of this list (the counts include them)", "reports"),
    # ======================================================================================================
    # Errors raised by the library (MyosolidError.code, phase "library") and usage errors of the command line
    # (phase "cli"). Not validation issues: they never appear in a report. The template says what the error
    # means and what to do; each raise site writes its own concrete message. tests/test_codes.py keeps this
    # section equal to what the source raises and triggers every entry.
    # ======================================================================================================
    # library: class defaults (a raise without code=; KnotError, TopologyError, ReconstructionError and
    # MyosolidError itself are always raised with a code, so their defaults are not registered)
    Code("PARAMETER_INVALID", "library", "error",
         "an argument (a degree, resolution, option, axis, range or size) is outside what the function accepts; "
         "the message names it, what was got and what is needed: pass a value in that domain (the CLI exits 2 "
         "for options that do not apply together)", "fields"),
    Code("SHAPE_INVALID", "library", "error",
         "an array has the wrong shape or holds values that are not finite numbers; the message gives the shape "
         "got and the one needed: pass an array of that shape", "arrays"),
    Code("DOCUMENT_INVALID", "library", "error",
         "loading refused a document that failed validation with no error of its own (under strict, warnings "
         "only); the exception's report lists every issue: fix them, or load without strict", "reports"),
    # library: B-spline bases and solids
    Code("DEGREE_INVALID", "library", "error",
         "a degree is below 1; every direction needs a degree of at least 1", "knots-count"),
    Code("KNOT_NOT_FINITE", "library", "error",
         "a knot is NaN or infinite; knots must be finite numbers", "knots-order"),
    Code("PARAMETER_NOT_FINITE", "library", "error",
         "a parameter (u, v or w) passed for evaluation is NaN or infinite; pass finite parameters", "parameters"),
    Code("PARAMETER_OUT_OF_DOMAIN", "library", "error",
         "a parameter of an open direction lies outside [0, 1]; clip or rescale the parameters into the domain "
         "(periodic directions wrap and never raise this)", "parameters"),
    Code("CONTROL_POINT_NOT_FINITE", "library", "error",
         "a control point has a NaN or infinite coordinate; every coordinate must be a finite number (mm)",
         "lattice"),
    Code("ELEVATION_UNCLAMPED", "library", "error",
         "degree elevation needs a clamped or a periodic knot vector; clamp the direction first (knot insertion) "
         "or elevate another direction", "knots-count"),
    Code("TRANSFER_NOT_EXACT", "library", "error",
         "the target basis does not contain the source basis, so no exact change of basis exists; use a target "
         "with the same or higher degree and every source knot (with enough multiplicity)", "knots-count"),
    # library: reconstruction from meshes, contours and fibre bundles
    Code("MESH_UNREADABLE", "library", "error",
         "the surface mesh file could not be read or decoded (a missing file, a damaged or unknown format); pass "
         "an STL, OBJ or PLY file, optionally compressed with xz or gzip", "reconstruction"),
    Code("MESH_TOO_LARGE", "library", "error",
         "the mesh file, or what it decompresses to, is larger than the reader's limit (512 MiB); decimate the "
         "mesh or raise the limit knowingly", "reconstruction"),
    Code("MESH_EMPTY", "library", "error",
         "the mesh file holds no triangles; pass a triangulated surface", "reconstruction"),
    Code("MESH_NOT_FINITE", "library", "error",
         "some mesh vertices are NaN or infinite; repair or re-export the mesh", "reconstruction"),
    Code("MESH_NOT_CLOSED", "library", "error",
         "the mesh is not closed (watertight), so planes do not cut it in closed contours; fill its holes first",
         "reconstruction"),
    Code("MESH_MULTIPLE_BODIES", "library", "error",
         "the mesh has several separate pieces; reconstruct one muscle surface at a time (split the mesh)",
         "reconstruction"),
    Code("CONTOUR_TOO_FEW", "library", "error",
         "fewer than 3 contours: the mesh is shorter than 3 spacings along the slice axis, or fewer than 3 planes "
         "cut it, or fewer than 3 contours were given; use a smaller spacing or another slice axis",
         "reconstruction"),
    Code("CONTOUR_MULTI_LOOP", "library", "error",
         "a slicing plane cuts the mesh in several loops and the policy is to refuse; keep the largest loop "
         "(--multi-loop largest) or reconstruct the pieces separately", "reconstruction"),
    Code("CONTOUR_BRANCHING_UNSUPPORTED", "library", "error",
         "the sections split in a way the branch policy does not model (splitting and merging between the "
         "same two levels, a loop joined to no part, parts each hanging from another's split in a ring, a part "
         "under 3 levels before a split, or children whose nearest parts of the parent's cap interleave so that "
         "no chord or slice separates them); keep the largest loop (--multi-loop largest)", "reconstruction"),
    Code("CONTOUR_DEGENERATE", "library", "error",
         "a contour encloses no area, or the first and last contours share a centroid, so they make no stack; "
         "pass closed, non-degenerate loops stacked along an axis", "reconstruction"),
    Code("CONTOUR_ORDER", "library", "error",
         "the contours are not ordered along the stack direction (from the first to the last centroid); sort "
         "them from one end of the muscle to the other", "reconstruction"),
    Code("BUNDLES_UNREADABLE", "library", "error",
         "the fibre-bundle file could not be read; check the path and its permissions", "reconstruction"),
    Code("BUNDLES_INVALID", "library", "error",
         "the fibre-bundle file is not in the expected form: CSV with the header bundle,group,index,x,y,z and "
         "numeric index and coordinates, or JSON with a list of bundles with points", "reconstruction"),
    Code("BUNDLES_TOO_FEW", "library", "error",
         "too few fibre bundles for the profile curves (at least the degree plus 2); digitise more bundles",
         "reconstruction"),
    Code("BUNDLES_DEGENERATE", "library", "error",
         "the bundles' start and end points have the same centroid, so they give no muscle axis; check that "
         "starts are origins and ends insertions", "reconstruction"),
    Code("TRACTS_UNREADABLE", "library", "error",
         "the tract file could not be read (missing, a folder, not UTF-8 text); check the path", "reconstruction"),
    Code("TRACTS_FORMAT", "library", "error",
         "the tract file's suffix is not one read: .trk, .tck, .vtk, .vtp, .csv or .mat", "reconstruction"),
    Code("TRACTS_TOO_LARGE", "library", "error",
         "the tract file is beyond the read limits (512 MiB, 200,000 tracts, 20 million points), checked before "
         "the points are read; split it", "reconstruction"),
    Code("TRACTS_INVALID", "library", "error",
         "the tract file is not in its format's form (the message gives the line, streamline or row): CSV needs "
         "tract (or bundle), x, y, z and optionally group and index; .mat needs tracts_xyz and fibindex",
         "reconstruction"),
    Code("TRACTS_NOT_FINITE", "library", "error",
         "a tract coordinate is NaN or infinite; fix or drop that tract", "reconstruction"),
    Code("TRACTS_EMPTY", "library", "error",
         "no tract in the file has two or more points", "reconstruction"),
    Code("TRACTS_UNITS", "library", "error",
         "the median step between tract points is outside 0.01-20 mm, so the points are not millimetres; "
         "convert them", "reconstruction"),
    Code("TRACTS_OUTSIDE", "library", "error",
         "the tracts do not lie in the muscle (no point inside its surface, or a fibre wholly outside): put the "
         "tracts and the mesh in one frame (.trk and .tck are read in RAS+ mm)", "reconstruction"),
    Code("TRACTS_NONE_KEPT", "library", "error",
         "cleaning dropped every tract (the message counts the reasons); relax the limits or check the frame",
         "reconstruction"),
    Code("TRACTS_TOO_FEW", "library", "error",
         "a fibre group has fewer than 8 tracts after cleaning, too few for a fibre-aligned solid; merge groups",
         "reconstruction"),
    Code("TRACTS_DEGENERATE", "library", "error",
         "the tracts span no cross-section (their mid points lie on one line across the fibres, or their region "
         "has no four corners in convex position)", "reconstruction"),
    Code("TRACTS_FOLDED", "library", "error",
         "the fibre-aligned solid folds (det J <= 0) at every smoothing and lattice tried; split the fibre "
         "group or give a lattice", "reconstruction"),
    Code("BUNDLES_NOT_OUTER", "library", "error",
         "a bundle lies inside the others, so the profile curve through the bundle ends turns back and the radial "
         "blend would fold; give outer bundles only, or sweep bundles at any depth into a fibre-aligned solid "
         "(reconstruct MESH --bundles FILE)", "reconstruction"),
    Code("ORIGIN_UNKNOWN", "library", "error",
         "the origin was asked as proximal or distal but the frame does not say whether the slice axis points "
         "superior or inferior; declare frame.axes (--frame-axes) or name the end (--origin low or high)",
         "orientation"),
    Code("RECONSTRUCT_FOLDED", "library", "error",
         "the solid fitted to the contours folds (its det J certificate found det J <= 0 still after its plane "
         "sections were untangled and, on a lattice chosen by tolerance, contour planes inserted), e.g. at a split, "
         "twisted or very thin section (a sheet a few mm thick), or at the outer surface where radial lines meet a "
         "thin protrusion (a spike) almost tangentially; the message says which; look at the multi-loop levels "
         "(--multi-loop refuse), use another lattice or spacing, or a mesh smoothed of such a feature", "jacobian"),
    # library: nesting and deformation
    Code("NESTING_OUTSIDE", "library", "error",
         "some points to be stored in the parent's (u, v, w) space lie outside the parent; move the child "
         "inside, or store its sample points instead of its control points", "nesting"),
    Code("NO_COMMON_POINTS", "library", "error",
         "the two solids share no sample points within the tolerance, so nothing links them; check that they "
         "touch, or raise the tolerance", "nesting"),
    Code("VOLUME_NOT_ADJUSTABLE", "library", "error",
         "the volume does not depend on the control points left free, so it cannot be brought to the target; "
         "free some boundary control points", "volume"),
    Code("REFIT_AXIS_SPLIT", "library", "error",
         "a cylinder's axis samples of one w index, which are one point, differ beyond the collapse tolerance, "
         "so the refit would ignore a move; move every copy together (Fit.move_samples)", "axis-samples"),
    Code("SAMPLE_NOT_FINITE", "library", "error",
         "a sample point (or a position given for one) is not finite; give finite coordinates (mm)", "samples"),
    Code("REFIT_FOLDED", "library", "error",
         "a refit asked to be certified folds (det J <= 0 somewhere) or turns left-handed; move the samples "
         "less far, or in smaller steps", "jacobian"),
    # library: exports
    Code("EXPORT_SUFFIX_MISMATCH", "library", "error",
         "the output file name's suffix says another format than the one asked for; give a name with the "
         "format's suffix, or ask for the format the suffix names (the CLI exits 2)", "exports"),
    Code("EXPORT_ELEMENT_INVERTED", "library", "error",
         "some exported elements are not positive (det J <= 0 at a corner or integration point) even at the "
         "finest grid allowed, or in the file as read back; the solid probably folds there: validate it",
         "exports"),
    Code("EXPORT_VOLUME_UNRESOLVED", "library", "error",
         "the exported mesh's volume stays off the solid's exact volume by more than the tolerance (default "
         "0.5 %) at the largest mesh allowed; start from a finer resolution, allow more cells or faces, or "
         "accept a larger --volume-tolerance", "exports"),
    Code("EXPORT_AXES", "library", "error",
         "the material axes (fibre and cross-fibre) read back from the written FEBio file are not unit and "
         "orthogonal, e.g. where a compartment's fibre direction vanishes; nothing was written: check "
         "the compartments with myosolid validate", "exports"),
    Code("EXPORT_MTU_LENGTH", "library", "error",
         "the muscle-tendon length given is not longer than the muscle belly, or more than three times it; give "
         "it in metres (a value in mm or cm is the usual cause)", "exports"),
    Code("EXPORT_MUSCLE_INVALID", "library", "error",
         "the simulator muscle has no valid parameters (force, fibre length, pennation, tendon slack length), "
         "or the written model lost or broke a muscle; give a longer muscle-tendon length or check the fibres",
         "exports"),
    # library: USD plugin and catalogue sources
    Code("USD_EXTENSION", "library", "error",
         "a USD file name must end in .usda, .usdc or .usd; rename the output", "usd"),
    Code("USD_PLUGIN_MISSING", "library", "error",
         "the installed package lacks the files of its USD schema plugin (plugInfo.json, generatedSchema.usda); "
         "reinstall myosolid", "usd"),
    Code("USD_PRIM_NAME", "library", "error",
         "a solid id cannot be turned into a USD prim name (it is empty or not a string); give every solid a "
         "non-empty string id", "usd-names"),
    Code("USD_REGISTER_TOO_LATE", "library", "error",
         "the Myosolid USD schema was registered after USD built its schema registry; call "
         "myosolid.usd_register() before opening any stage, or set PXR_PLUGINPATH_NAME before importing pxr",
         "usd"),
    Code("USD_SCHEMA_GENERATION", "library", "error",
         "usdGenSchema failed on the schema source (its error output is in the message); fix schema.usda or "
         "the USD installation", "usd"),
    Code("SOURCE_NOT_FOUND", "library", "error",
         "the bundled source data (muscles/recipes.json, muscles/sources) was not found; run from a checkout of "
         "the repository", "reconstruction"),
    # cli: usage errors of the command line (exit status 2 unless the entry says otherwise)
    Code("OUTPUT_IS_INPUT", "cli", "error",
         "the output path is one of the command's inputs, which writing would destroy; write somewhere else "
         "(exit 2)", "limits"),
    Code("FILE_UNWRITABLE", "cli", "error",
         "the output file could not be written (a missing folder, no permission, a full disk); nothing was "
         "written: choose a writable path (exit 1)", "limits"),
]

CODES: dict[str, Code] = {c.code: c for c in _ENTRIES}
assert len(CODES) == len(_ENTRIES), "duplicate code"
