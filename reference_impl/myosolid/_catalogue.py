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
from ._compartments import SoleusTargets, frame_direction, soleus_compartments
from ._document import Muscle, SolidRecord, dumps, save, to_document
from ._errors import MyosolidError
from ._fibres import SOLEUS_REFERENCES, architecture
from ._fit import Fit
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
COLOURS = {"whole": "#bbbbbb", "posterior": "#c0392b", "anterior": "#2874a6", "marginal": "#d4ac0d"}


def catalogue_root() -> Path:
    """The ``muscles/`` folder of a checkout."""
    here = Path(__file__).resolve()
    for root in (here.parents[2], Path.cwd()):
        if (root / "muscles" / "recipes.json").exists():
            return root / "muscles"
    raise MyosolidError("muscles/recipes.json not found (run from a checkout)", code="SOURCE_NOT_FOUND")


def _render(muscle: Muscle, path: Path, frame: dict, view: str, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    up = frame_direction(frame, "superior")
    side = "left" if muscle.muscle.get("side") == "right" else "right"
    look = frame_direction(frame, "anterior" if view == "posterior" else side)
    right = np.cross(look, up)
    fig = plt.figure(figsize=(4.0, 6.0), dpi=100)
    ax = fig.add_axes((0, 0, 1, 0.93), projection="3d")
    allpts = []
    for rec in muscle.solids.values():
        group = rec.fibre_group or "whole"
        mesh = rec.solid.boundary_mesh((2, 48, 48) if group != "whole" else (2, 64, 64))
        v = mesh.vertices @ np.stack([right, look, up]).T  # screen x, depth, screen y
        allpts.append(v)
        tri = v[mesh.faces]
        alpha = 0.12 if group == "whole" else 0.95
        col = Poly3DCollection(tri, facecolor=COLOURS.get(group, "#7d3c98"), edgecolor="none", alpha=alpha)
        ax.add_collection3d(col)
    pts = np.concatenate(allpts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo), zoom=1.05)
    ax.view_init(elev=0, azim=-90)
    ax.set_axis_off()
    label = {"posterior": "posterior view", "lateral": "side view"}[view]
    fig.text(0.5, 0.965, f"{title}\n{label}", ha="center", va="center", fontsize=8)
    handles = [plt.Rectangle((0, 0), 1, 1, color=COLOURS[g]) for g in ("posterior", "anterior", "marginal")]
    fig.legend(handles, ["posterior", "anterior", "marginal"], loc="lower center", ncol=3, fontsize=7, frameon=False)
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def build_entry(recipe: dict, out_dir: Path, sources: Path, *, progress=None) -> dict:
    """Build one catalogue entry; returns its index record (raises ReconstructionError if refused)."""
    say = progress or (lambda m: None)
    src = sources / recipe["source"]
    rec = reconstruct_mesh(src, spacing=recipe["spacing_mm"], progress=say)
    whole = rec.solid
    comps, calib = soleus_compartments(whole, recipe["frame"], targets=SoleusTargets())
    say(f"compartments: {', '.join(c.id for c in comps)}; posterior share {calib['reached']['posterior_share']:.3f}")
    solids = {"whole": SolidRecord("whole", whole, name="whole muscle", fibre_group="whole",
                                   sample_parameters=rec.fit.sample_parameters, sample_points=rec.samples,
                                   fit_report=rec.report)}
    for c in comps:
        fit = Fit.for_solid(c.solid)
        solids[c.id] = SolidRecord(c.id, c.solid, name=f"{c.group} compartment ({c.id.replace('_', ' ')})",
                                   fibre_group=c.group, sample_parameters=fit.sample_parameters,
                                   sample_points=c.solid.evaluate(fit.sample_parameters))
    muscle = Muscle(
        solids=solids,
        muscle={k: v for k, v in {"name": recipe["name"], "side": recipe["side"], "species": "Homo sapiens",
                                  "fma_id": recipe.get("fma_id"), "subject": recipe["subject"]}.items()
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
            "modelled": ["The marginal, posterior and anterior compartments and their fibre paths are modelled: no "
                         "real compartment boundaries or fibre coordinates are available for this subject. They are "
                         "calibrated to published architecture (posterior compartments 80 % of the volume, fascicles "
                         "about 37 mm, pennation about 31 degrees with posterior 12 degrees above anterior).",
                         "The whole-muscle solid's w direction runs along the muscle; it is not a fibre direction."],
            "notes": f"Rebuilt by `myosolid catalogue build` ({GENERATOR}) from axial contours every "
                     f"{recipe['spacing_mm']:g} mm."},
        nesting=[c.link for c in comps], generator=GENERATOR,
        extras={"catalogue": {"id": recipe["id"], "calibration": _round(calib)}})
    arch = architecture(muscle, n_fibres=1000)
    for sid, a in arch["solids"].items():
        if sid != "whole":
            muscle.solids[sid].architecture_report = _round(a)
    muscle.extras["catalogue"]["architecture"] = _round({g: a for g, a in arch["groups"].items()})
    entry_dir = out_dir / recipe["id"]
    doc_path = save(muscle, entry_dir / f"{recipe['id']}.myosolid.json")
    from ._usd import export_usd, register
    register()
    usd_path = export_usd(muscle, entry_dir / f"{recipe['id']}.usdc",
                          lods={"low": (2, 24, 24), "medium": (4, 48, 64)}, n_fibres=48)
    from ._export import export_boundary
    glb = export_boundary(muscle, entry_dir / f"{recipe['id']}.glb", resolution=(2, 48, 64))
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


def _readme(recipe, muscle, fit_report, arch, calib) -> str:
    d = fit_report["surface_distance"]["both"]
    g = arch["groups"]
    vol = {k: v["volume_mm3"] for k, v in g.items() if k != "whole"}
    share = (vol.get("posterior", 0) + vol.get("marginal", 0)) / sum(vol.values())
    rows = []
    for name in ("posterior", "anterior", "marginal"):
        a = g[name]
        rows.append(f"| {name} | {a['volume_mm3'] / 1000:.1f} | {a['fibre_length_mm']['mean']:.1f} +/- "
                    f"{a['fibre_length_mm']['sd']:.1f} | {a['attachment_angle_deg']['origin']['mean']:.1f} | "
                    f"{a['pcsa_mm2']['volume_over_length'] / 100:.1f} |")
    rid = recipe["id"]
    return f"""# {recipe['title']}

A B-spline solid reconstruction of the **{recipe['side']} soleus** of the {recipe['subject']},
with modelled **marginal, posterior and anterior** compartments nested in the whole-muscle solid.
Generated by `myosolid catalogue build`; do not edit by hand.

![posterior view]({rid}_posterior.png) ![side view]({rid}_lateral.png)

| file | what |
| --- | --- |
| `{rid}.myosolid.json` | the Myosolid document (format 1.0): the whole muscle and {len(muscle.solids) - 1} compartment solids, nesting links, fit and architecture reports |
| `{rid}.usdc` | the same as USD, with preview meshes and fibres for any USD runtime |
| `{rid}.glb` | boundary meshes, one part per solid |
| `{rid}_posterior.png`, `{rid}_lateral.png` | pictures, fibre groups coloured |

## Provenance and licence

- Source: `{recipe['source']}` (real data): {recipe['subject']}. Contours every {recipe['spacing_mm']:g} mm.
- **Licence: {recipe['license']}.** {recipe['attribution']}
{"- Share-alike: derivatives must carry the same licence." + chr(10) if "SA" in recipe['license'] else ""}- **Modelled, not measured:** the compartments and their fibre paths. No real compartment
  boundaries or fibre coordinates are available; they are calibrated against published
  architecture (below). The whole-muscle solid's w runs along the muscle, not along fibres.
- Units: mm. Frame: {recipe['frame']['description']}; +x {recipe['frame']['axes']['x']}, +y {recipe['frame']['axes']['y']}, +z {recipe['frame']['axes']['z']}.

Cite: {'; '.join(recipe['references'])}

## Fit of the whole muscle (against its source mesh, 10 mm contours)

| measure | value |
| --- | --- |
| surface distance, both ways (mean / p95 / max) | {d['mean_mm']:.3f} / {d['p95_mm']:.3f} / {d['max_mm']:.2f} mm |
| volume | {fit_report['volume']['solid_mm3'] / 1000:.1f} cm^3 (mesh {fit_report['volume']['mesh_mm3'] / 1000:.1f}, {100 * fit_report['volume']['relative_error']:+.2f} %) |
| cross-section area between contours (median / max error) | {100 * fit_report['mid_plane_areas']['median_relative_error']:.2f} % / {100 * fit_report['mid_plane_areas']['max_relative_error']:.1f} % |
| det J | {fit_report['jacobian']['status']} |
| lattice | {'x'.join(map(str, fit_report['parameters']['shape']))}, degree {tuple(fit_report['parameters']['degree'])}, radial map {fit_report['parameters']['radial']} |

## Architecture (modelled compartments) beside published figures

| group | volume (cm^3) | fibre length (mm) | pennation against the aponeurosis (deg) | PCSA V/L (cm^2) |
| --- | --- | --- | --- | --- |
{chr(10).join(rows)}

| figure | this entry | published |
| --- | --- | --- |
| posterior compartments' share of the compartments' volume | {share:.2f} | {PUBLISHED['posterior_share']['value']} [Bolsterlee 2018] |
| fascicle length | {np.average([g[k]['fibre_length_mm']['mean'] for k in vol], weights=list(vol.values())):.1f} mm | {PUBLISHED['fascicle_length_mm']['value']} [Bolsterlee 2018]; cadaveric 44.0 mm [Ward 2009] |
| pennation (posterior / anterior) | {g['posterior']['attachment_angle_deg']['origin']['mean']:.1f} / {g['anterior']['attachment_angle_deg']['origin']['mean']:.1f} deg | {PUBLISHED['pennation_deg']['value']} [Bolsterlee 2018]; cadaveric 28.3 deg [Ward 2009] |
| whole-muscle volume | {fit_report['volume']['solid_mm3'] / 1000:.0f} cm^3 | {PUBLISHED['volume_cm3']['value']} [Bolsterlee 2018] |

Calibration: deep aponeurosis at u = {calib['u_deep']:.3f} of the whole muscle, anterior half-width
{calib['anterior_half_width_v']:.3f} in v; the compartments cover
{100 * calib['reached']['compartments_share_of_muscle']:.0f} % of the whole muscle's volume.
Pennation here is the fibre's angle against the tangent plane of its attachment (the deep
aponeurosis), after Agur et al. 2003.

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
"""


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
