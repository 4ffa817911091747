"""The registry of validation codes.

Codes are stable UPPER_SNAKE strings: never renamed, never reused. A retired code
stays here with ``deprecated=True``. Each has a phase, a default severity, a
message template (``str.format`` fields filled from the issue's ``args``) and the
anchor of its rule in ``spec/1.0/format.md``. The spec's code table is generated
from this registry (``spec/generate.py``) and a test keeps it fresh.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Code", "CODES", "SEVERITIES", "PHASES"]

SEVERITIES = ("error", "warning", "info", "hint")
PHASES = ("read", "version", "schema", "semantic", "strict", "usd")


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
         "the member \"{member}\" is not part of format 1.0 and is ignored", "unknown-members"),
    Code("SCHEMA_OTHER", "schema", "error", "{reason}", "fields"),
    # semantic: what the schema cannot say
    Code("ARRAY_DATA_LENGTH", "semantic", "error", "shape {shape} holds {need} values; data has {got}", "arrays"),
    Code("ARRAY_SHAPE", "semantic", "error", "shape {got}; need {need}", "arrays"),
    Code("ARRAY_TOO_LARGE", "semantic", "error", "shape {shape} holds {size} values; the limit is {limit}", "limits"),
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
    Code("JACOBIAN_FOLDED", "semantic", "error",
         "the solid folds: det J = {value:.3g} (relative to its mean) at (u, v, w) = {where}", "jacobian"),
    Code("JACOBIAN_UNDECIDED", "semantic", "warning",
         "det J > 0 could not be proven (lower bound {bound:.3g}); smallest sample {value:.3g} at {where}",
         "jacobian"),
    Code("JACOBIAN_NOT_CERTIFIED", "semantic", "info",
         "det J was sampled at {samples} points (smallest {value:.3g} of the mean), not certified: the lattice "
         "needs {nodes} certificate nodes, over the budget of {budget}; validate with --certify to prove it",
         "jacobian"),
    Code("INTERNAL_CHECK_ERROR", "semantic", "error", "a check could not run: {reason}", "reports"),
    Code("FIBRE_GROUP_UNKNOWN", "semantic", "warning",
         "the fibre group \"{group}\" is not defined by the format (known: {known})", "fibre-groups"),
    Code("NESTING_TARGET_MISSING", "semantic", "error", "the nesting {role} \"{id}\" names no solid", "nesting"),
    Code("NESTING_SELF", "semantic", "error", "the solid \"{id}\" is nested in itself", "nesting"),
    Code("NESTING_MULTIPLE_PARENTS", "semantic", "error",
         "the solid \"{id}\" is nested in both \"{first}\" and \"{second}\"; a child has one parent", "nesting"),
    Code("NESTING_CYCLE", "semantic", "error", "nesting links form a cycle: {cycle}", "nesting"),
    Code("NESTING_SHAPE", "semantic", "error", "nesting parameters have shape {got}; need {need}", "nesting"),
    Code("NESTING_OUT_OF_DOMAIN", "semantic", "error",
         "{count} nested parameters lie outside the parent's domain [0, 1]^3 (first: {value})", "nesting"),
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
         "the licence \"{license}\" is not an SPDX identifier this validator knows", "provenance"),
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
    Code("REPORT_TRUNCATED", "read", "info", "{left_out} more issues were left out of this list (the counts include them)",
         "reports"),
]

CODES: dict[str, Code] = {c.code: c for c in _ENTRIES}
assert len(CODES) == len(_ENTRIES), "duplicate code"
