"""The catalogue: curated, reproducible soleus solids built from the bundled source meshes.

``muscles/recipes.json`` lists the entries; :func:`build_catalogue` rebuilds
every one (reconstruction from axial contours, modelled compartments nested in
the whole muscle, architecture against published figures) and writes, per
entry: the document, a USD file, a boundary GLB, two PNG pictures and a
README, plus ``muscles/index.json``. The same sources give the same bytes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ._atomic import atomic_write_bytes, atomic_write_text
from ._compartments import SoleusTargets, partition_measures, soleus_compartments
from ._document import Muscle, SolidRecord, save
from ._errors import MyosolidError, ParameterError
from ._fibres import SOLEUS_REFERENCES, architecture, architecture_markdown, fibre_polylines, seed_fibres
from ._frames import frame_direction
from ._kernels import one_blas_thread
from ._reconstruct import reconstruct_mesh, sha256_of
from ._version import __version__

__all__ = ["build_catalogue", "build_entry", "catalogue_root", "PUBLISHED"]

GENERATOR = f"myosolid {__version__} catalogue"
PUBLISHED = {
    "volume_cm3": {"value": "356 +/- 58 (in vivo MRI, 6 young adults)", "source": "Bolsterlee2018"},
    "posterior_share": {"value": "0.80 +/- 0.05", "source": "Bolsterlee2018"},
    "fascicle_length_mm": {"value": "37 +/- 8, equal across compartments", "source": "Bolsterlee2018"},
    "pennation_deg": {"value": "31 +/- 3; posterior about 12 above anterior", "source": "Bolsterlee2018"},
    "cadaveric": {"value": "fibre length 44.0 mm, pennation 28.3 deg, PCSA 51.8 cm^2 (21 limbs)",
                  "source": "Ward2009"},
}
COLOURS = {"whole": "#bbbbbb", "posterior": "#c0392b", "anterior": "#2874a6", "marginal": "#d4ac0d",
           "aponeurosis": "#7f8c8d"}
GROUPS = ("posterior", "anterior", "marginal")  # the soleus's muscular compartments, in README order


def catalogue_root() -> Path:
    """The ``muscles/`` folder of a checkout."""
    here = Path(__file__).resolve()
    for root in (here.parents[2], Path.cwd()):
        if (root / "muscles" / "recipes.json").exists():
            return root / "muscles"
    raise MyosolidError("muscles/recipes.json not found (run from a checkout)", code="SOURCE_NOT_FOUND")


def _render(muscle: Muscle, path: Path, frame: dict, view: str, title: str) -> None:
    """A picture of the muscle's outline with the compartments' fibres coloured by group, origin and
    insertion labelled."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    side = muscle.muscle.get("side")
    toward = "anterior" if view == "posterior" else "medial"
    up = frame_direction(frame, "superior")
    look = frame_direction(frame, toward, side=side)
    if up is None or look is None:
        raise ParameterError(f"frame: the {view} picture needs the superior and {toward} directions; the frame's "
                             f"axes ({frame.get('axes')}, side {side}) do not give both")
    right = np.cross(look, up)
    screen = np.stack([right, up])  # (2, 3): screen x and y
    fig = plt.figure(figsize=(4.0, 6.4), dpi=100)
    ax = fig.add_axes((0.02, 0.06, 0.96, 0.86))
    whole = muscle["whole"]
    outline = whole.boundary_mesh((2, 48, 64))
    xy = outline.vertices @ screen.T
    from matplotlib.collections import PolyCollection
    ax.add_collection(PolyCollection(xy[outline.faces], facecolors="#e3e3e3", edgecolors="none", zorder=0))
    total = sum(r.solid.volume() for r in muscle.solids.values() if r.fibre_group in GROUPS)
    for i, rec in enumerate(muscle.solids.values()):
        group = rec.fibre_group or "whole"
        if group not in GROUPS:
            continue
        uv = seed_fibres(rec.solid, max(6, int(round(240 * rec.solid.volume() / total))), seed=i)
        poly = fibre_polylines(rec.solid, uv, 17) @ screen.T
        for line in poly:
            ax.plot(line[:, 0], line[:, 1], color=COLOURS[group], lw=0.6, alpha=0.85, zorder=1)
    ends = {"origin": whole.evaluate([[0.0, 0.0, 0.0]])[0] @ screen.T,
            "insertion": whole.evaluate([[0.0, 0.0, 1.0]])[0] @ screen.T}
    for name, at in ends.items():
        ax.plot(*at, marker="o", color="black", ms=4, zorder=2)
        ax.annotate(f"{name} (w = {0 if name == 'origin' else 1})", at, xytext=(6, 0), textcoords="offset points",
                    fontsize=7, va="center")
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set_axis_off()
    label = {"posterior": "posterior view", "lateral": "medial view"}[view]
    fig.text(0.5, 0.96, f"{title}\n{label}, superior up; fibres by group", ha="center", va="center", fontsize=8)
    handles = [plt.Line2D([0], [0], color=COLOURS[g], lw=2) for g in GROUPS]
    fig.legend(handles, list(GROUPS), loc="lower center", ncol=3, fontsize=7, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def build_entry(recipe: dict, out_dir: Path, sources: Path, *, progress=None) -> dict:
    """Build one catalogue entry; returns its index record (raises ReconstructionError if refused)."""
    say = progress or (lambda m: None)
    src = sources / recipe["source"]
    # the catalogue keeps the uniform lattice (24 points a ring) for every entry; a fold there is untangled in the
    # contour planes. The compartments follow the whole muscle's knot lines (see _compartments)
    rec = reconstruct_mesh(src, spacing=recipe["spacing_mm"], frame=recipe["frame"], origin="proximal",
                           shape="uniform", progress=say)
    whole = rec.solid
    comps, calib = soleus_compartments(whole, recipe["frame"], targets=SoleusTargets())
    say(f"compartments: {len(comps)} solids, fibre layers {_layers_text(calib)}; posterior share "
        f"{calib['reached']['posterior_share']:.3f}")
    part = partition_measures(whole, [c.solid for c in comps], n=2000)
    calib["partition"] = part
    say(f"partition: coverage {100 * part['coverage']:.2f} %, overlap {100 * part['overlap']:.2f} %, volume sum "
        f"{part['volume_sum_ratio']:.4f} of the whole")
    solids = {"whole": SolidRecord("whole", whole, name="whole muscle", fibre_group="whole",
                                   sample_parameters=rec.fit.sample_parameters, sample_points=rec.samples,
                                   fit_report=rec.report)}
    for c in comps:
        what = "median septum" if c.group == "aponeurosis" else f"{c.group} compartment"
        solids[c.id] = SolidRecord(c.id, c.solid, name=f"{what} ({c.id.replace('_', ' ')})", fibre_group=c.group)
    muscle = Muscle(
        solids=solids,
        muscle={k: v for k, v in {"name": recipe["name"], "side": recipe["side"], "species": "Homo sapiens",
                                  "fma_id": recipe.get("fma_id"), "subject": recipe["subject"],
                                  "origin": rec.origin}.items()
                if v is not None},
        frame=dict(recipe["frame"]),
        provenance={
            "method": "contours",
            "sources": [{"name": Path(recipe["source"]).name, "kind": "real", "license": recipe["source_license"],
                         "sha256": sha256_of(src)},
                        {"name": "soleus compartment model (Bolsterlee et al. 2018 calibration)", "kind": "modelled"}],
            "license": recipe["license"], "attribution": recipe["attribution"],
            "references": list(recipe["references"]) + [SOLEUS_REFERENCES[k] for k in ("Bolsterlee2018", "Agur2003",
                                                                                      "Ward2009")],
            "modelled": ["The marginal, posterior and anterior compartments, the median septum and their fibre paths "
                         "are modelled: no real compartment boundaries or fibre coordinates are available for this "
                         "subject. Together they partition the whole muscle. They are calibrated to published "
                         "architecture (posterior compartments 80 % of the volume; pennation against the line of "
                         "action 31 degrees on average with posterior 12 degrees above anterior); fascicle length "
                         "follows from the muscle's thickness and is reported beside the published 37 mm.",
                         "The whole-muscle solid's w direction runs along the muscle; it is not a fibre direction."],
            "notes": f"Rebuilt by `myosolid catalogue build` ({GENERATOR}) from axial contours every "
                     f"{recipe['spacing_mm']:g} mm."},
        nesting=[c.link for c in comps], generator=GENERATOR,
        extras={"catalogue": {"id": recipe["id"], "calibration": _round(calib)}})
    arch = architecture(muscle, n_fibres=1000)
    for sid, a in arch["solids"].items():
        if sid != "whole":
            muscle.solids[sid].architecture_report = {k: v for k, v in a.items() if k != "fibre_group"}
    assert muscle.extras is not None  # set by the Muscle(...) above
    muscle.extras["catalogue"]["architecture"] = _round({g: a for g, a in arch["groups"].items()})
    entry_dir = out_dir / recipe["id"]
    doc_path = save(muscle, entry_dir / f"{recipe['id']}.myosolid.json")
    from ._usd import export_usd, register
    register()
    usd_path = export_usd(muscle, entry_dir / f"{recipe['id']}.usdc",
                          lods={"low": (2, 24, 24), "medium": (4, 48, 64)}, n_fibres=48)
    from ._export import export_boundary
    compartments = [i for i in muscle.solids if i != "whole"]
    glb = export_boundary(muscle, entry_dir / f"{recipe['id']}.glb", resolution=(2, 48, 64), solids=compartments).path
    pngs = []
    for view in ("posterior", "lateral"):
        p = entry_dir / f"{recipe['id']}_{view}.png"
        _render(muscle, p, recipe["frame"], view, recipe["title"])
        pngs.append(p)
    readme = _readme(recipe, muscle, rec.report, arch, calib)
    atomic_write_text(entry_dir / "README.md", readme)
    say(f"wrote {entry_dir}")
    files = [doc_path, usd_path, glb, *pngs, entry_dir / "README.md"]
    return {"id": recipe["id"], "title": recipe["title"], "license": recipe["license"],
            "document": f"{recipe['id']}/{doc_path.name}",
            "files": {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files},
            "solids": list(muscle.solids), "fibre_groups": sorted(muscle.fibre_groups())}


def _round(obj, digits: int = 10):
    """Numbers rounded for stable, readable reports."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: _round(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_round(v, digits) for v in obj]
    return obj


def _layers_text(calib: dict) -> str:
    """The fibre layers of each sector (set per sector, from its own depth), in layout order."""
    return ", ".join(f"`{s}` {n}" for s, n in calib["sector_layers"].items())


def _depths_text(calib: dict) -> str:
    return ", ".join(f"{g} {v['depth_mm']:.1f} mm" for g, v in calib["layers"].items())


def _untangled_row(fit_report: dict) -> str:
    moved = fit_report["parameters"].get("untangled_sections") or []
    if not moved:
        return ""
    heights = ", ".join(f"{m['at_mm']:.0f}" for m in moved)
    return (f"| plane sections untangled (the fit folded; these sections' interior samples moved in their plane) | "
            f"{len(moved)}, at z = {heights} mm; largest move {max(m['moved_mm'] for m in moved):.2f} mm |\n")


def _multi_loop_row(fit_report: dict) -> str:
    events = [e for e in fit_report["contours"]["multi_loop_events"] if e.get("policy") == "largest"]
    if not events:
        return ""
    where = "; ".join(f"z = {e['height_mm']:.0f} mm: {e['loops']} loops, {e['dropped_area_mm2']:.2f} mm^2 left out "
                      f"beside {e['kept_area_mm2']:.1f} mm^2 kept" for e in events)
    return f"| contour levels with more than one loop (the largest kept) | {where} |\n"


def literature_rows(arch: dict, fit_report: dict) -> list[tuple[str, str, str]]:
    """Each published figure beside this entry's value (rows of the README's calibration table)."""
    g = arch["groups"]
    vol = {k: g[k]["volume_mm3"] for k in GROUPS}
    share = (vol["posterior"] + vol["marginal"]) / sum(vol.values())
    lf = np.average([g[k]["fibre_length_mm"]["mean"] for k in GROUPS], weights=list(vol.values()))
    pen = np.average([g[k]["pennation_line_of_action_deg"]["mean"] for k in GROUPS], weights=list(vol.values()))
    post, ant = (g[k]["pennation_line_of_action_deg"]["mean"] for k in ("posterior", "anterior"))
    return [
        ("posterior compartments' share of the muscular compartments' volume", f"{share:.2f}",
         f"{PUBLISHED['posterior_share']['value']} [Bolsterlee 2018]"),
        ("fascicle length (volume-weighted mean)", f"{lf:.1f} mm",
         f"{PUBLISHED['fascicle_length_mm']['value']} [Bolsterlee 2018]; cadaveric 44.0 mm [Ward 2009]"),
        ("pennation (volume-weighted mean)", f"{pen:.1f} deg",
         f"{PUBLISHED['pennation_deg']['value']} [Bolsterlee 2018]; cadaveric 28.3 deg [Ward 2009]"),
        ("pennation, posterior minus anterior", f"{post - ant:.1f} deg", "about 12 [Bolsterlee 2018]"),
        ("whole-muscle volume", f"{fit_report['volume']['solid_mm3'] / 1000:.0f} cm^3",
         f"{PUBLISHED['volume_cm3']['value']} [Bolsterlee 2018]"),
    ]


def _readme(recipe, muscle, fit_report, arch, calib) -> str:
    d = fit_report["surface_distance"]["both"]
    part = calib["partition"]
    lit = "\n".join(f"| {a} | {b} | {c} |" for a, b, c in literature_rows(arch, fit_report))
    table = architecture_markdown(arch, keys=[*GROUPS, "aponeurosis"])
    n_comp = len(muscle.solids) - 1
    rid = recipe["id"]
    return f"""# {recipe['title']}

A B-spline solid reconstruction of the **{recipe['side']} soleus** of the {recipe['subject']},
with modelled **marginal, posterior and anterior** compartments nested in the whole-muscle solid.
Generated by `myosolid catalogue build`; do not edit by hand.

![posterior view]({rid}_posterior.png) ![medial view]({rid}_lateral.png)

| file | what |
| --- | --- |
| `{rid}.myosolid.json` | the Myosolid document (format 1.0): the whole muscle and {n_comp} compartment solids, \
nesting links, fit and architecture reports |
| `{rid}.usdc` | the same as USD, with preview meshes and fibres for any USD runtime |
| `{rid}.glb` | glTF 2.0 (metres, +Y superior, +Z anterior): the compartments, one node each, a material per \
fibre group |
| `{rid}_posterior.png`, `{rid}_lateral.png` | pictures: posterior and medial views, fibres coloured by group, \
origin and insertion labelled |

## Provenance and licence

- Source: `{recipe['source']}` (real data): {recipe['subject']}. Contours every {recipe['spacing_mm']:g} mm.
- **Licence: {recipe['license']}.** {recipe['attribution']}
{"- Share-alike: derivatives must carry the same licence." + chr(10) if "SA" in recipe['license'] else ""}\
- **Modelled, not measured:** the compartments, the septum and their fibre paths. No real
  compartment boundaries or fibre coordinates are available; they are calibrated against published
  architecture (below). The whole-muscle solid's w runs along the muscle, not along fibres.
- Units: mm. Frame: {recipe['frame']['description']}; \
+x {recipe['frame']['axes']['x']}, +y {recipe['frame']['axes']['y']}, +z {recipe['frame']['axes']['z']}.

Cite: {'; '.join(recipe['references'])}

## Fit of the whole muscle (against its source mesh, 10 mm contours)

| measure | value |
| --- | --- |
| surface distance, both ways (mean / p95 / max) | {d['mean_mm']:.3f} / {d['p95_mm']:.3f} / {d['max_mm']:.2f} mm |
| volume | {fit_report['volume']['solid_mm3'] / 1000:.1f} cm^3 \
(mesh {fit_report['volume']['mesh_mm3'] / 1000:.1f}, {100 * fit_report['volume']['relative_error']:+.2f} %) |
| cross-section area between contours (median / max error) | \
{100 * fit_report['mid_plane_areas']['median_relative_error']:.2f} % / \
{100 * fit_report['mid_plane_areas']['max_relative_error']:.1f} % |
| det J | {fit_report['jacobian']['status']} |
{_untangled_row(fit_report)}{_multi_loop_row(fit_report)}\
| lattice | {'x'.join(map(str, fit_report['parameters']['shape']))}, \
degree {tuple(fit_report['parameters']['degree'])}, radial map {fit_report['parameters']['radial']} |

## Compartments

{n_comp} solids nested in the whole muscle partition it: the median septum (group `aponeurosis`,
u <= {calib['septum_u']:g} of the whole) and, around it, the anterior compartment (two halves either
side of the most anterior line), a marginal strip on each side and the posterior compartment, in
fibre layers between the septum and the surface ({_layers_text(calib)}). Measured on {part['points']} points
uniform in the whole muscle: **{100 * part['coverage']:.2f} %** of its volume lies in a compartment,
**{100 * part['overlap']:.2f} %** in two; their exact volumes add up to {part['volume_sum_ratio']:.4f} of
the whole's. Every compartment's w runs from its origin (the septum side) to its insertion (the
surface), distally along the muscle; the whole muscle's w = 0 is its proximal end (origin).

## Architecture (modelled compartments)

{table}

Pennation is the angle between a fibre's chord and the whole muscle's line of action (origin-face
centroid to insertion-face centroid), in [0, 90) degrees; the attachment angle is the fibre's angle
against the tangent plane of its origin face, after Agur et al. 2003; PCSA = V cos(pennation) / L.
The same numbers are printed by `myosolid architecture {recipe['id']}.myosolid.json --fibres 1000`.

## Calibration beside published figures

| figure | this entry | published |
| --- | --- | --- |
{lit}

Calibrated: the posterior share (anterior width) and each group's pennation (distal shift of its
fibres). Fascicle length is not calibrated: it follows from the muscle's thickness from the septum
to the surface at mid-length ({_depths_text(calib)}), shared among a whole number of fibre layers
chosen so that a fibre at the target pennation is about 37 mm long, and is reported as it comes.

References: [Bolsterlee 2018] {SOLEUS_REFERENCES['Bolsterlee2018']} [Agur 2003] {SOLEUS_REFERENCES['Agur2003']}
[Ward 2009] {SOLEUS_REFERENCES['Ward2009']}

## Use it

```python
import myosolid as ms
muscle = ms.load("{rid}.myosolid.json")
whole = muscle["whole"]                       # the BSplineSolid
print(ms.architecture(muscle)["groups"]["posterior"]["fibre_length_mm"])
```

USD: open `{rid}.usdc` in any USD runtime (previews need no plugin); for the typed schema set
`PXR_PLUGINPATH_NAME` to `myosolid.usd_plugin_path()`.
Simulators: `myosolid export {rid}.myosolid.json --to feb -o {rid}.feb` (FEBio),
`--to osim` (OpenSim), `--to mjcf` (MuJoCo), `--to vtu` (VTK with fibres).
{recipe.get("export_note", "") + chr(10) if recipe.get("export_note") else ""}\
Every export carries the licence and attribution above (glTF `asset.copyright`, the volumetric exports'
JSON sidecar, the OpenSim model's credits, the MuJoCo model's text).
"""


@one_blas_thread()
def build_catalogue(out: Path | None = None, *, only: list[str] | None = None, progress=None) -> dict:
    """Rebuild the catalogue from ``muscles/recipes.json`` into ``out`` (default: ``muscles/``)."""
    root = catalogue_root()
    out = Path(out) if out is not None else root
    recipes = json.loads((root / "recipes.json").read_text())
    say = progress or (lambda m: None)
    built, refused = [], []
    from ._errors import ReconstructionError
    for r in recipes["entries"]:
        if only and r["id"] not in only:
            continue
        say(f"== {r['id']}")
        try:
            built.append(build_entry(r, out, root / "sources", progress=say))
        except ReconstructionError as exc:
            refused.append({"id": r["id"], "title": r["title"], "code": exc.code, "reason": exc.args[0]})
            say(f"refused [{exc.code}]: {exc.args[0]}")
    index = {"catalogue": recipes["catalogue"], "format_version": "1.0", "generator": GENERATOR,
             "description": recipes["description"], "entries": built, "refused": refused}
    if not only:
        atomic_write_text(out / "index.json", json.dumps(index, indent=2, sort_keys=True) + "\n")
    return index
