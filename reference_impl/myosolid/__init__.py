"""Myosolid: deformable muscle models built from B-spline solids.

The reference implementation of the Myosolid format. Public names by topic:

Engine
    :class:`BSplineSolid` (evaluate, jacobian, evaluate_grid, volume,
    jacobian_certificate, boundary_mesh, isocurve, isosurface, insert_knots,
    elevate_degree, subvolume, transformed), :class:`BSplineBasis`,
    :class:`BSplineCurve`, :class:`BSplineSurface`, :class:`JacobianCertificate`,
    :class:`VolumeRule` (the exact volume, its gradient and its cubic along a line),
    :class:`FoldMonitor` and :class:`FoldReport` (the certificate per animation frame),
    :func:`uniform_knots`, :func:`transfer_matrix`.
Canonical shapes
    :func:`box`, :func:`cylinder`, :func:`tube`.
Display
    :class:`BasisTable`, :class:`PointTable`, :class:`BoundaryTessellation`.
Format 1.0
    :func:`load`, :func:`save`, :class:`Muscle`, :class:`SolidRecord`,
    :class:`NestingLink`, :class:`DocumentError`, :func:`validate_file`,
    :func:`validate_bytes`, :func:`validate_document`, :class:`Report`,
    :class:`Issue`, :data:`CODES`, :data:`FORMAT_VERSION`.
Reconstruction
    :func:`read_mesh`, :func:`slice_mesh`, :class:`ContourStack`,
    :class:`ContourCVSF` (:class:`MirroredCVSF` seen from its other end), :class:`BundleCVSF`, :class:`Bundle`,
    :func:`read_bundles`, :class:`Fit`, :func:`fit_solid`,
    :func:`reconstruct_mesh`, :class:`Reconstruction`; measured fibres:
    :func:`read_tracts`, :class:`Tracts`, :func:`clean_tracts`,
    :class:`CleanedTracts`, :class:`TractCVSF`, :func:`reconstruct_tracts`,
    :func:`fibre_solids`, :func:`add_fibre_solids`, :func:`tract_architecture`.
Deformation, nesting, fibres
    :func:`preserve_volume`, :class:`VolumeProjection`,
    :class:`ViscoelasticNetwork`, :func:`invert` (and ``BSplineSolid.invert``),
    :func:`embed`, :func:`nested_solid`, :func:`update_nested`, :class:`Nesting`,
    :class:`Animation` and :class:`Frame` (interactive frames),
    :func:`link_common_points`, :class:`CommonPoints`,
    :func:`seed_fibres`, :func:`fibre_polylines`, :func:`fibre_direction`,
    :func:`fibre_field` and :class:`FibreField` (the one fibre field),
    :func:`architecture`.
Exports
    :func:`export` to every format of :data:`EXPORT_FORMATS`.
USD
    :func:`usd_plugin_path` (no pxr import), :func:`usd_register`,
    :func:`export_usd`, :func:`import_usd`, :func:`validate_usd`.
Numbers and errors
    :class:`Tolerances`, :data:`DEFAULT_TOLERANCES`, :class:`MyosolidError` and
    its subclasses.

Units are millimetres throughout; parameters (u, v, w) are in [0, 1]^3.
"""

from . import _anatomy  # noqa: F401  (registers the anatomical checks with the validator)
from ._animation import Animation, Frame
from ._basis import BSplineBasis, transfer_matrix, uniform_knots
from ._branches import BranchedReconstruction, branched_muscle, reconstruct_muscle
from ._codes import CODES
from ._compartments import partition_measures, soleus_compartments
from ._contours import BranchedStack, ContourStack, read_mesh, slice_branches, slice_mesh
from ._cvsf import Bundle, BundleCVSF, ContourCVSF, MirroredCVSF, TractCVSF, read_bundles
from ._deform import ViscoelasticNetwork, VolumeProjection, preserve_volume
from ._document import CommonPointsLink, DocumentError, Muscle, NestingLink, SolidRecord, from_document, load, save
from ._errors import KnotError, MyosolidError, ParameterError, ReconstructionError, ShapeError, TopologyError
from ._export import EXPORT_FORMATS, ExportResult, export
from ._fibre_solids import add_fibre_solids, fibre_solids, reconstruct_tracts, tract_architecture
from ._fibres import (
                      FibreField,
                      architecture,
                      architecture_markdown,
                      fibre_direction,
                      fibre_field,
                      fibre_polylines,
                      seed_fibres,
)
from ._fit import Fit, fit_solid
from ._folds import FoldMonitor, FoldReport
from ._frames import frame_direction
from ._nesting import CommonPoints, Nesting, embed, invert, link_common_points, nested_solid, update_nested
from ._reconstruct import DEFAULT_TOLERANCE_MM, Reconstruction, choose_lattice, fit_contour_sets, reconstruct_mesh
from ._shapes import box, cylinder, ring_radius_factor, tube
from ._solid import AXES, TOPOLOGIES, BSplineSolid, JacobianCertificate, VolumeRule
from ._surfaces import BSplineCurve, BSplineSurface
from ._tessellate import BasisTable, BoundaryTessellation, PointTable
from ._tolerances import DEFAULT_TOLERANCES, Tolerances
from ._tracts import TRACT_LIMITS, CleanedTracts, Tracts, clean_tracts, read_tracts
from ._usd import export_usd, import_usd, validate_usd
from ._usd import plugin_path as usd_plugin_path
from ._usd import register as usd_register
from ._validate import Issue, Report, validate_bytes, validate_document, validate_file
from ._version import __version__
from ._versions import FORMAT_VERSION

__all__ = [
    "EXPORT_FORMATS", "ExportResult", "export",
    "export_usd", "import_usd", "usd_plugin_path", "usd_register", "validate_usd",
    "ViscoelasticNetwork", "VolumeProjection", "architecture", "architecture_markdown", "embed", "frame_direction",
    "partition_measures", "soleus_compartments", "fibre_direction", "fibre_polylines",
    "Animation", "Frame", "CommonPoints", "Nesting", "PointTable", "VolumeRule", "invert", "link_common_points",
    "nested_solid", "preserve_volume", "seed_fibres", "update_nested",
    "TRACT_LIMITS", "CleanedTracts", "FibreField", "TractCVSF", "Tracts", "add_fibre_solids", "clean_tracts",
    "fibre_field", "fibre_solids", "read_tracts", "reconstruct_tracts", "tract_architecture",
    "Bundle", "BundleCVSF", "ContourCVSF", "MirroredCVSF", "ContourStack", "Fit", "ReconstructionError",
    "Reconstruction",
    "fit_contour_sets", "fit_solid", "DEFAULT_TOLERANCE_MM", "choose_lattice", "read_bundles", "read_mesh",
    "reconstruct_mesh", "slice_mesh", "BranchedReconstruction", "BranchedStack", "branched_muscle",
    "reconstruct_muscle", "slice_branches",
    "CODES", "DocumentError", "FORMAT_VERSION", "Issue", "Muscle", "NestingLink", "CommonPointsLink", "Report",
    "SolidRecord",
    "from_document", "load",
    "save", "validate_bytes", "validate_document", "validate_file",
    "AXES", "TOPOLOGIES", "BSplineBasis", "BSplineCurve", "BSplineSolid", "BSplineSurface", "BasisTable",
    "FoldMonitor", "FoldReport",
    "BoundaryTessellation", "DEFAULT_TOLERANCES", "JacobianCertificate", "KnotError", "MyosolidError",
    "ParameterError", "ShapeError", "Tolerances", "TopologyError", "__version__", "box", "cylinder",
    "ring_radius_factor", "transfer_matrix", "tube", "uniform_knots",
]
