"""Fibres from measured data: fibre-aligned solids against held-out tracts (issue: measured fibres).

Two data sets, both synthetic tractography with a known field (no licensed muscle tractography is bundled):

* a pennate spindle (``tests/synthetic_tracts.py``): exact surface, fibres climbing from the deep to the
  superficial face, curving with depth and fanning across;
* the real Visible Human Male soleus surface (CC BY 4.0) with a known unipennate field inside it, tilted
  25 +/- 5 degrees from the muscle's long axis.

Tracts are noisy (0.3 mm), 60 % cut short, 6 % spurious. Every other tract is fitted, the rest held out.
At the held-out tracts' points inside the muscle, the angle between ``fibre_field`` and (a) the held-out
tract's own tangent (its chord over +/-3 mm), (b) the exact field; beside the k-nearest-neighbour field of
the fitted (cleaned) tracts at the same points (k = 5). Goals: median <= 10 deg and no worse than kNN,
p90 <= 25 deg, the field defined at >= 95 % of the points, whole-muscle surface within 0.5 mm mean of the
mesh, reconstruction (whole muscle + fibre solids) under 30 s.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _common import Goals, arguments, header, single_thread

single_thread()

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

import myosolid as ms  # noqa: E402
from myosolid._fibre_solids import tract_tangents  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests import synthetic_tracts as st  # noqa: E402

VHM = ROOT / "muscles" / "sources" / "visible-human-du-soleus" / "VHM_Right_Muscle_Soleus_smooth.stl.xz"


def angles(a, b):
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("nd,nd->n", a, b)), 0.0, 1.0)))


def knn_field(lines, pts, k=5):
    fp = np.concatenate(lines)
    ft = np.concatenate([tract_tangents(x) for x in lines])
    _, idx = cKDTree(fp).query(pts, k=k)
    d = ft[idx]
    d = d * np.sign(np.einsum("nkd,nd->nk", d, d[:, 0]))[..., None]
    d = d.sum(axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def run(name, mesh, tracts, info, field, inside, goals):
    print(f"## {name}: {len(tracts)} tracts ({sum(i is None for i in info)} spurious)")
    t0 = time.perf_counter()
    rec = ms.reconstruct_mesh(mesh, spacing=10.0, origin="low")
    t_whole = time.perf_counter() - t0
    fit_idx = list(range(0, len(tracts), 2))
    fit_half = ms.Tracts([tracts[i] for i in fit_idx], ["fibres"] * len(fit_idx))
    t1 = time.perf_counter()
    solids, report = ms.reconstruct_tracts(rec.solid, mesh, fit_half)
    t_fibres = time.perf_counter() - t1
    muscle = ms.Muscle(solids={"whole": rec.record()})
    ms.add_fibre_solids(muscle, solids)
    held = [tracts[i] for i in range(1, len(tracts), 2) if info[i] is not None]
    pts = np.concatenate(held)
    tang = np.concatenate([tract_tangents(x) for x in held])
    keep = inside(pts)
    pts, tang = pts[keep], tang[keep]
    f = ms.fibre_field(muscle, pts)
    whole_k = f.solids.index("whole") if "whole" in f.solids else -2
    ok = f.defined & (f.solid != whole_k)
    c = report["cleaning"]
    print(f"  cleaning: kept {c['kept']} of {c['read']}; dropped {c['dropped']}; {c['extrapolated']} extrapolated")
    for s in solids:
        fo = s.report["follow"]
        print(f"  solid {s.id!r}: lattice {'x'.join(map(str, s.report['shape']))}, w lines "
              f"{fo['distance_to_fibre_mm']['mean']:.2f} mm (mean) from their tracts, det J "
              f"{s.report['jacobian']['status']}")
    ours = angles(f.direction[ok], tang[ok])
    knn = knn_field(ms.clean_tracts(fit_half, mesh, report["architecture"]["from_tracts"][solids[0].id]
                                    ["line_of_action"]).tracts.polylines, pts[ok])
    theirs = angles(knn, tang[ok])
    truth = field(pts[ok])
    print(f"  {len(pts)} held-out points inside the muscle; field defined at {100 * ok.mean():.1f} % "
          f"({100 * (f.inside & ok).mean():.1f} % inside a fibre-aligned solid, the rest within the 10 mm reach "
          "of one)")
    print(f"  against held-out tangents: fibre_field median {np.median(ours):.2f}, p90 {np.percentile(ours, 90):.2f} "
          f"deg; kNN median {np.median(theirs):.2f}, p90 {np.percentile(theirs, 90):.2f} deg")
    print(f"  against the exact field:   fibre_field median {np.median(angles(f.direction[ok], truth)):.2f}, p90 "
          f"{np.percentile(angles(f.direction[ok], truth), 90):.2f} deg; kNN median "
          f"{np.median(angles(knn, truth)):.2f}, p90 {np.percentile(angles(knn, truth), 90):.2f} deg")
    d = rec.report["surface_distance"]["both"]
    print(f"  whole muscle: surface distance mean {d['mean_mm']:.3f} mm, p95 {d['p95_mm']:.3f} mm; reconstruction "
          f"{t_whole:.1f} s (whole, with its report) + {t_fibres:.1f} s (tracts) = {t_whole + t_fibres:.1f} s")
    a = report["architecture"]
    for s in solids:
        fs, ft = a["from_solids"][s.id], a["from_tracts"][s.id]
        print(f"  architecture {s.id!r}: fibre length {fs['fibre_length_mm']['mean']:.1f} mm (tracts "
              f"{ft['fascicle_length_mm']['mean']:.1f}), pennation {fs['pennation_line_of_action_deg']['mean']:.1f} "
              f"deg (tracts {ft['pennation_line_of_action_deg']['mean']:.1f}), PCSA "
              f"{fs['pcsa_mm2']['with_pennation'] / 100:.1f} cm^2 (tracts "
              f"{ft['pcsa_mm2']['with_pennation'] / 100:.1f})")
    goals.check(f"{name}: median angle", float(np.median(ours)), 10.0, " deg", higher_is_better=False)
    goals.check(f"{name}: median angle vs kNN (ours - kNN)", float(np.median(ours) - np.median(theirs)), 0.0,
                " deg", higher_is_better=False)
    goals.check(f"{name}: p90 angle", float(np.percentile(ours, 90)), 25.0, " deg", higher_is_better=False)
    goals.check(f"{name}: field defined", float(100 * ok.mean()), 95.0, " %")
    goals.check(f"{name}: surface distance mean", float(d["mean_mm"]), 0.5, " mm", higher_is_better=False)
    goals.check(f"{name}: reconstruction", t_whole + t_fibres, 30.0, " s", higher_is_better=False)
    print()


def main() -> int:
    arguments(__doc__)
    header("Myosolid fibres-from-tracts benchmark", ["myosolid", "numpy", "scipy", "nibabel"])
    goals = Goals()
    mesh = st.spindle_mesh()
    tracts, info = st.tractography(300, seed=0)
    run("pennate spindle", mesh, tracts, info, st.field, st.inside, goals)
    vhm = ms.read_mesh(VHM)
    field = st.unipennate_in_mesh(vhm)
    tracts, info = st.tracts_in_mesh(vhm, field, 400, seed=2)
    from myosolid._tracts import SurfaceTest
    run("VHM soleus surface, synthetic tracts", vhm, tracts, info, field, SurfaceTest(vhm).inside, goals)
    return goals.finish()


if __name__ == "__main__":
    sys.exit(main())
