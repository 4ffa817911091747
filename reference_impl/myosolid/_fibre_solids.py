"""Fibre-aligned solids from measured fibres: tractography or digitised bundles -> box solids whose w lines follow them.

tracts (``_tracts``) -> cleaned against the muscle surface -> per fibre group a
:class:`TractCVSF` swept through the tracts (``_cvsf``) -> fitted at the basis
maxima (``_fit``) -> samples held inside the whole muscle (``_nesting``: each is
located in the whole solid's (u, v, w), those outside are moved onto its boundary)
-> refitted, certified (det J > 0) and nested (``stores: sample_points``), so the
fibre solids follow every deformation of the muscle.

The report says what the cleaning kept and why it dropped the rest, how closely
each solid's w lines follow its tracts (distance and angle), and the
architecture twice: from the fibre-aligned solids (:func:`architecture`) and
directly from the cleaned tracts (:func:`tract_architecture`, as the
tractography literature reports it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ._cvsf import TractCVSF
from ._document import Muscle, NestingLink, SolidRecord
from ._errors import ParameterError, ReconstructionError
from ._fibres import distribution as stats
from ._fibres import group_architecture, line_of_action
from ._fit import Fit, default_bases
from ._kernels import one_blas_thread
from ._nesting import invert
from ._solid import BSplineSolid
from ._tracts import CleanedTracts, SurfaceTest, Tracts, clean_tracts, polyline_lengths
from ._typing import FloatArray

__all__ = ["FibreSolid", "fibre_solids", "tract_architecture", "tract_tangents", "default_fibre_shape",
           "add_fibre_solids", "read_tract_groups", "smoothed_length", "reconstruct_tracts", "tract_report"]


@dataclass
class FibreSolid:
    """One fibre-aligned solid: its id, group, solid, samples, their parameters in the parent, and its report."""

    id: str
    group: str
    solid: BSplineSolid
    samples: FloatArray
    sample_parameters: FloatArray
    parent_parameters: FloatArray | None
    report: dict
    tracts: list


def default_fibre_shape(n_tracts: int, mean_length: float) -> tuple[int, int, int]:
    """Lattice of a fibre-aligned box: across the fibres about one control point per 3 x 3 tracts (4 to 8),
    along them one per 8 mm of fibre plus the degree (5 to 12)."""
    across = int(np.clip(round(np.sqrt(n_tracts) / 3.0), 4, 8))
    along = int(np.clip(round(mean_length / 8.0) + 3, 5, 12))
    return across, across, along


def tract_tangents(line: FloatArray, window: float = 3.0) -> FloatArray:
    """Unit tangents of a polyline at its points: the chord over about ``window`` mm either side."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    lo = np.searchsorted(s, s - window, side="left")
    hi = np.minimum(np.searchsorted(s, s + window, side="right") - 1, len(s) - 1)
    lo = np.minimum(lo, np.maximum(hi - 1, 0))
    hi = np.maximum(hi, np.minimum(lo + 1, len(s) - 1))
    t = line[hi] - line[lo]
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)


def _follow(solid: BSplineSolid, lines, n_w: int = 129) -> dict:
    """How closely the solid's w lines follow tracts: for each tract, the fibre through its mid point
    (located by inversion); the distance from every tract point to that fibre (densely sampled) and the angle
    between the tract's tangent and dV/dw at the tract's points."""
    mids = np.array([x[len(x) // 2] for x in lines])
    p, ok = invert(solid, mids)
    dist: list = []
    w = np.linspace(0.0, 1.0, n_w)
    for x, pm, good in zip(lines, p, ok, strict=True):
        if not good:
            continue
        fibre = solid.evaluate(np.column_stack([np.full(n_w, pm[0]), np.full(n_w, pm[1]), w]))
        d, _ = cKDTree(fibre).query(x)
        dist.append(d)
    pts = np.concatenate(list(lines))
    tang = np.concatenate([tract_tangents(x) for x in lines])
    q, inside = invert(solid, pts)
    J = solid.jacobian(q[inside])
    f = J[:, :, 2] / np.linalg.norm(J[:, :, 2], axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("nd,nd->n", f, tang[inside])), 0.0, 1.0)))
    dd = np.concatenate(dist) if dist else np.full(1, np.nan)
    return {"distance_to_fibre_mm": {"mean": float(dd.mean()), "p95": float(np.percentile(dd, 95)),
                                     "tracts": int(ok.sum())},
            "tracts_with_mid_point_outside": int((~ok).sum()),
            "angle_to_tracts_deg": {"median": float(np.median(ang)), "p90": float(np.percentile(ang, 90))},
            "tract_points_inside": float(inside.mean()),
            "method": "per tract whose mid point lies in the solid: the fibre through that point, sampled at 129 w, "
                      "nearest-point distances (tracts_with_mid_point_outside counts the others); angles between "
                      "each tract's chord over +/-3 mm and dV/dw at its points inside the solid (as lines)"}


def tract_architecture(lines, *, line: FloatArray, volume_mm3: float, end_normals: FloatArray | None = None) -> dict:
    """Architecture measured directly on tracts (mm, deg), as the tractography literature reports it.

    Fascicle length is the arc length of a cubic polynomial fitted to the tract (after cleaning and
    extrapolation; the polyline's own length grows with the tracking noise, about 20 % at 0.3 mm noise and
    1 mm steps); pennation against the line
    of action is the angle between the tract's chord and the line (as lines); pennation against the
    attachment surface is the angle between the tract's end tangent (a line through its last 10 mm) and the
    surface's tangent plane there (from the surface normal, where the tract reached the surface); PCSA is
    volume x cos(mean pennation) / mean fascicle length.
    """
    line = np.asarray(line, dtype=np.float64) / np.linalg.norm(line)
    lengths = np.array([smoothed_length(x) for x in lines])
    chords = np.array([x[-1] - x[0] for x in lines])
    chords /= np.linalg.norm(chords, axis=1, keepdims=True)
    pen = np.degrees(np.arccos(np.clip(np.abs(chords @ line), 0.0, 1.0)))
    out: dict = {"tracts": int(len(lines)), "fascicle_length_mm": stats(lengths),
                 "pennation_line_of_action_deg": stats(pen)}
    if end_normals is not None:
        for e, name in ((0, "origin"), (1, "insertion")):
            nrm = end_normals[:, e]
            good = np.all(np.isfinite(nrm), axis=1)
            if not good.any():
                continue
            tan = np.array([tract_tangents(x, 10.0)[-1 if e else 0] for x in lines])[good]
            a = np.degrees(np.arcsin(np.clip(np.abs(np.einsum("nd,nd->n", tan, nrm[good])), 0.0, 1.0)))
            out.setdefault("attachment_angle_deg", {})[name] = {**stats(a), "tracts": int(good.sum())}
    theta = float(np.radians(pen.mean()))
    out["pcsa_mm2"] = {"volume_over_length": float(volume_mm3 / lengths.mean()),
                       "with_pennation": float(volume_mm3 * np.cos(theta) / lengths.mean())}
    out["line_of_action"] = line.tolist()
    return out


def smoothed_length(x: FloatArray, degree: int = 3, n: int = 101) -> float:
    """Arc length (mm) of a polynomial of ``degree`` fitted by least squares to a polyline against its chord
    length parameter, from its first to its last point (as the MuscleDTI toolbox smooths tracts)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
    if s[-1] <= 0:
        return 0.0
    t = s / s[-1]
    deg = min(degree, len(x) - 1)
    coef = np.polynomial.polynomial.polyfit(t, x, deg)
    y = np.polynomial.polynomial.polyval(np.linspace(0.0, 1.0, n), coef).T
    return float(np.linalg.norm(np.diff(y, axis=0), axis=1).sum())


def read_tract_groups(path) -> dict:
    """``tract,group`` CSV: the fibre group of each tract by its name in the tract file (or its index)."""
    import csv
    from pathlib import Path

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReconstructionError(f"{path}: cannot read ({exc})", code="TRACTS_UNREADABLE") from None
    reader = csv.DictReader(text.splitlines())
    if not reader.fieldnames or not {"tract", "group"} <= set(reader.fieldnames):
        raise ReconstructionError(f"{path}: need the CSV header tract,group", code="TRACTS_INVALID")
    out = {}
    for line, r in enumerate(reader, start=2):
        g = (r["group"] or "").strip()
        if not g:
            raise ReconstructionError(f"{path}: line {line}: empty group", code="TRACTS_INVALID")
        out[r["tract"]] = g
    return out


def _held_samples(parent: BSplineSolid, solid: BSplineSolid, grid, n: int = 65
                  ) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """Samples of a fibre solid held inside its parent.

    Each (u, v) column of samples is one w line of the first fit. Its part inside the parent (the longest run
    of ``n`` points located in the parent, each end refined by bisection) takes the column's samples at the same
    relative w, so fibres end on the parent's boundary; a column whose line lies wholly outside is first moved
    towards the middle line (u, v) = (0.5, 0.5) (bisection) until it meets the parent. Returns (samples in
    lattice order, their parameters in the parent, which samples changed).
    """
    gu, gv, gw = (np.asarray(g, dtype=np.float64) for g in grid)
    uu, vv = (x.ravel() for x in np.meshgrid(gu, gv, indexing="ij"))
    uv = np.column_stack([uu, vv])
    m = len(uu)
    w = np.linspace(0.0, 1.0, n)

    def lines(at, ws):   # (k, 2) columns, (len(ws),) or (k, len(ws)) w values -> (k, len, 3)
        ws = np.broadcast_to(ws, (len(at), np.shape(ws)[-1]))
        p = np.column_stack([np.repeat(at[:, 0], ws.shape[1]), np.repeat(at[:, 1], ws.shape[1]), ws.ravel()])
        return solid.evaluate(p).reshape(len(at), ws.shape[1], 3)

    def inside_of(at):
        _, ok = invert(parent, lines(at, w).reshape(-1, 3))
        return ok.reshape(len(at), n)

    ok = inside_of(uv)
    out = np.flatnonzero(~ok.any(axis=1))
    if out.size:
        centre = np.array([[0.5, 0.5]])
        if not inside_of(centre).any():
            raise ReconstructionError("the fibre-aligned solid's middle fibre lies outside the muscle: the tracts "
                                      "and the mesh disagree", code="TRACTS_OUTSIDE")
        lo, hi = np.zeros(out.size), np.ones(out.size)
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            hit = inside_of(centre + mid[:, None] * (uv[out] - centre)).any(axis=1)
            lo, hi = np.where(hit, mid, lo), np.where(hit, hi, mid)
        uv[out] = centre + lo[:, None] * (uv[out] - centre)
        ok[out] = inside_of(uv[out])
    cut = ~ok.all(axis=1)
    wa, wb = np.zeros(m), np.ones(m)
    ends = []   # (column, inside w, outside w, which end)
    for c in np.flatnonzero(cut):
        idx = np.flatnonzero(ok[c])
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        best = max(runs, key=len)
        wa[c], wb[c] = w[best[0]], w[best[-1]]
        if best[0] > 0:
            ends.append((c, w[best[0]], w[best[0] - 1], 0))
        if best[-1] < n - 1:
            ends.append((c, w[best[-1]], w[best[-1] + 1], 1))
    if ends:   # every cut end refined at once
        col = np.array([e[0] for e in ends])
        a = np.array([e[1] for e in ends])
        b = np.array([e[2] for e in ends])
        for _ in range(12):
            mid = 0.5 * (a + b)
            _, inside = invert(parent, solid.evaluate(np.column_stack([uv[col], mid])))
            a, b = np.where(inside, mid, a), np.where(inside, b, mid)
        which = np.array([e[3] for e in ends])
        wa[col[which == 0]] = a[which == 0]
        wb[col[which == 1]] = a[which == 1]
    samples = lines(uv, wa[:, None] + (wb - wa)[:, None] * gw[None, :]).reshape(-1, 3)
    pp, inside = invert(parent, samples)
    if not inside.all():   # a few the inversion cannot bring in: onto the parent at the nearest domain point
        for k, basis in enumerate(parent.bases):
            pp[:, k] = pp[:, k] % 1.0 if basis.periodic else np.clip(pp[:, k], 0.0, 1.0)
        samples = np.where(inside[:, None], samples, parent.evaluate(pp))
    changed = np.repeat(cut | np.isin(np.arange(m), out), len(gw))
    return samples, pp, changed


def _grown(parent: BSplineSolid, cvsf: TractCVSF, *, most: float = 1.6, keep: float = 0.95, n: int = 49
           ) -> TractCVSF:
    """The sweep with its chart's outline grown, bin by bin, towards the muscle: the tracts stop short of the
    surface, so the outermost fibres lie beyond them. Each bin's radius grows (bisection, up to ``most`` times)
    while the sweep's line there stays at least ``keep`` inside the parent; the growth is then limited to
    that of each bin's neighbours, so the outline stays smooth."""
    theta, r = cvsf.outline
    centre = cvsf.chart_centre
    w = np.linspace(0.0, 1.0, n)
    dirs = np.column_stack([np.cos(theta), np.sin(theta)])

    def fraction(lam):
        q = centre + (lam * r)[:, None] * dirs
        _, ok = invert(parent, cvsf.lines_at(q, w).reshape(-1, 3))
        return ok.reshape(len(q), n).mean(axis=1)

    lo = np.ones(len(r))
    hi = np.full(len(r), most)
    good = fraction(hi) >= keep
    lo[good] = hi[good]
    for _ in range(7):
        mid = 0.5 * (lo + hi)
        ok = fraction(mid) >= keep
        lo = np.where(ok | good, np.where(good, lo, mid), lo)
        hi = np.where(ok | good, hi, mid)
    lam = np.minimum.reduce([lo, np.roll(lo, 1), np.roll(lo, -1)])
    grown = cvsf.with_outline(lam * r)
    grown.inflate = float(np.mean(lam))
    return grown


def _trimmed(x: FloatArray, margin: float) -> FloatArray:
    """A polyline with ``margin`` mm of arc length taken off each end (kept whole if shorter than 4 margins)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
    if margin <= 0 or s[-1] <= 4 * margin:
        return x
    inner = (s > margin) & (s < s[-1] - margin)
    a = np.array([np.interp(margin, s, x[:, d]) for d in range(3)])
    b = np.array([np.interp(s[-1] - margin, s, x[:, d]) for d in range(3)])
    return np.vstack([a, x[inner], b])


def fibre_solids(cleaned: CleanedTracts, parent: BSplineSolid | None = None, *, groups: dict | None = None,
                 shape=None, degree=(3, 3, 3), end_margin_mm: float = 0.5, prefix: str = "fibres",
                 progress=None) -> list[FibreSolid]:
    """Fit one fibre-aligned box solid per fibre group of cleaned tracts (see the module notes).

    Parameters
    ----------
    cleaned : CleanedTracts
    parent : BSplineSolid, optional
        The whole muscle: samples are held inside it (and the solids nested in it).
    groups : dict of str to str, optional
        Group by tract id, overriding the tracts' own.
    shape : (n_u, n_v, n_w), optional
        Default :func:`default_fibre_shape`.
    end_margin_mm : float
        The sweep runs through the tracts less this much at each end, so that its end faces lie just inside
        the surface the tracts end on (and inside the whole solid fitted to it): cutting fibres at the
        whole solid's boundary, where the two surfaces differ, would crease the end faces.

    Raises
    ------
    ReconstructionError
        ``TRACTS_TOO_FEW`` (a group with fewer than 8 tracts), ``TRACTS_FOLDED`` (det J <= 0 somewhere:
        the message names the group and (u, v, w)).
    """
    say = progress or (lambda msg: None)
    tr = cleaned.tracts
    names = [groups.get(i, g) if groups else g for i, g in zip(tr.ids, tr.groups, strict=True)]
    by_group: dict = {}
    for k, g in enumerate(names):
        by_group.setdefault(g, []).append(k)
    out = []
    for g, idx in by_group.items():
        t0 = time.perf_counter()
        lines = [tr.polylines[k] for k in idx]
        swept = [_trimmed(x, end_margin_mm) for x in lines]
        if len(lines) < 8:
            raise ReconstructionError(f"fibre group {g!r} has {len(lines)} tracts after cleaning; a fibre-aligned "
                                      "solid needs at least 8 (merge it with another group)", code="TRACTS_TOO_FEW")
        base = tuple(shape) if shape else default_fibre_shape(len(lines), float(polyline_lengths(lines).mean()))
        if any(n <= d for n, d in zip(base, degree, strict=True)):
            raise ParameterError(f"shape {base}: need more control points than the degree {tuple(degree)} per "
                                 "direction")
        # the cross-validated smoothing first, then stronger, and a finer lattice across: the first that certifies
        tries = []
        found = None
        cert = None
        plain = TractCVSF(swept)
        grown = _grown(parent, plain) if parent is not None else plain
        wider = (base[0] + 2, base[1] + 2, base[2])
        strong = plain.smoothing * 10.0 + 0.9 * len(lines) / 100
        # (chart blend, smoothing, lattice): the chart grown to the muscle first; then its corners, then its
        # sides, straightened (each fold seen so far sits at the chart's corners and edges, where fibres shrink)
        plan = [(blend, sm, sh) for blend in (None, 0.6, 1.0, 1.3, 1.6, 2.0)
                for sm, sh in ((plain.smoothing, base), (plain.smoothing, wider), (strong, base))]
        if shape:
            plan = [(bl, sm, sh) for bl, sm, sh in plan if sh == base]
        charts: dict = {}
        seen = set()
        for blend, sm, sh in plan:
            key = (blend, sm)
            if key not in charts:
                cv = grown if blend is None else grown.with_blend(blend)
                charts[key] = cv if sm == plain.smoothing else cv.with_smoothing(sm)
            if (charts[key].blend, sm, sh) in seen:   # a blend below the chart's least is that least: tried
                continue
            seen.add((charts[key].blend, sm, sh))
            cv = charts[key]
            fit = Fit(default_bases(sh, degree, "box"), "box")
            moved = np.zeros(fit.n_samples, dtype=bool)
            pparams = None
            samples = cv.on_grid(*fit.sample_grid).reshape(-1, 3)
            solid = fit.solid(samples, method="partitioned")
            try:
                if parent is not None:
                    samples, pparams, moved = _held_samples(parent, solid, fit.sample_grid)
                    solid = fit.solid(samples, method="partitioned")
            except ReconstructionError:
                tries.append({"inflate": cv.inflate, "blend": cv.blend, "smoothing": cv.smoothing, "shape": list(sh),
                              "jacobian": "a fibre outside the muscle"})
                continue
            cert = solid.jacobian_certificate()
            tries.append({"inflate": cv.inflate, "blend": cv.blend, "smoothing": cv.smoothing, "shape": list(sh),
                          "jacobian": cert.status, "where": [round(float(x), 4) for x in cert.where]})
            if cert.status != "folded":
                found = (cv, sh, solid, fit, samples, moved, pparams, cert)
                break
            say(f"  group {g!r}: lattice {'x'.join(map(str, sh))}, smoothing {cv.smoothing:.3g}, chart blend "
                f"{cv.blend:.2f} folds near (u, v, w) = {np.round(cert.where, 2).tolist()}; trying the next")
        sid = prefix if len(by_group) == 1 else f"{prefix}_{g}"
        if found is None:
            where = np.round(cert.where, 3).tolist() if cert is not None else "its boundary"
            raise ReconstructionError(
                f"the fibre-aligned solid of group {g!r} folds (det J <= 0) near (u, v, w) = "
                f"{where} at every smoothing and lattice tried ({len(tries)}): its tracts "
                "cross or fan out too sharply for one box; split the group (--tract-groups) or give --fibre-shape",
                code="TRACTS_FOLDED")
        cvsf, sh, solid, fit, samples, moved, pparams, cert = found
        share = solid.volume() / parent.volume() if parent is not None else float("nan")
        rep = {"group": g, "tracts": len(lines), "shape": list(sh), "degree": list(degree),
               "smoothing": cvsf.smoothing, "samples_moved_into_parent": int(moved.sum()),
               "volume_share_of_parent": share,
               "jacobian": {"status": cert.status, "lower_bound": cert.lower_bound, "where": list(cert.where)},
               "tries": tries, "chart_blend": cvsf.blend, "chart_inflate": cvsf.inflate,
               "follow": _follow(solid, lines)}
        rep["time_s"] = time.perf_counter() - t0
        fo = rep["follow"]
        say(f"fibre solid {sid!r}: {len(lines)} tracts, lattice {'x'.join(map(str, sh))}; "
            f"{100 * fo['tract_points_inside']:.0f} % of tract points inside it ({fo['tracts_with_mid_point_outside']} "
            f"tracts' mid points outside), {100 * share:.0f} % of the muscle's volume; w lines within "
            f"{fo['distance_to_fibre_mm']['mean']:.2f} mm (mean) of the tracts inside, angle median "
            f"{fo['angle_to_tracts_deg']['median']:.1f} deg; det J {cert.status} ({len(tries)} "
            f"{'try' if len(tries) == 1 else 'tries'})")
        out.append(FibreSolid(sid, g, solid, samples, fit.sample_parameters, pparams, rep, idx))
    return out


def add_fibre_solids(muscle: Muscle, solids: list[FibreSolid], *, parent: str | None = "whole",
                     parent_fibres: bool = False) -> Muscle:
    """Add fibre-aligned solids to a muscle document, nested in ``parent`` (by their samples) when given.

    The parent's own fibre group is removed unless ``parent_fibres``: once measured fibres describe the
    muscle, the whole solid's ``w`` (along the muscle) is not a fibre direction, and fibre-aligned solids
    cover the tracts' region, not a partition of the muscle (spec ``#fibre-aligned``).
    """
    if parent is not None and not parent_fibres and parent in muscle.solids:
        muscle.solids[parent].fibre_group = None
    for fs in solids:
        if fs.id in muscle.solids:
            raise ParameterError(f"solid id {fs.id!r} is already in the document")
        muscle.solids[fs.id] = SolidRecord(fs.id, fs.solid, name=f"fibre-aligned ({fs.group})", fibre_group=fs.group,
                                           sample_parameters=fs.sample_parameters, sample_points=fs.samples,
                                           fit_report=fs.report)
        if parent is not None and fs.parent_parameters is not None:
            muscle.nesting.append(NestingLink(fs.id, parent, "sample_points", fs.parent_parameters))
    return muscle


def tract_report(cleaned: CleanedTracts, solids: list[FibreSolid], *, line, volume_mm3: float, n_fibres: int = 2000
                 ) -> dict:
    """The fit report's ``tracts`` member: cleaning, per solid follow and architecture, architecture from tracts."""
    arch_solids = {fs.id: group_architecture([fs.solid], n_fibres, 1000 * i, np.asarray(line))
                   for i, fs in enumerate(solids)}
    from_tracts = {}
    for fs in solids:
        idx = fs.tracts
        lines = [cleaned.tracts.polylines[k] for k in idx]
        from_tracts[fs.id] = tract_architecture(lines, line=np.asarray(line), volume_mm3=fs.solid.volume(),
                                                end_normals=cleaned.end_normals[idx])
    return {"cleaning": cleaned.report, "solids": {fs.id: fs.report for fs in solids},
            "architecture": {"from_solids": arch_solids, "from_tracts": from_tracts,
                             "whole_muscle_volume_mm3": float(volume_mm3)}}


def tracts_for(muscle_solid: BSplineSolid, mesh, tracts: Tracts, **clean) -> tuple[CleanedTracts, FloatArray]:
    """Clean tracts against the muscle mesh, oriented along the whole solid's line of action."""
    line = line_of_action([muscle_solid])
    return clean_tracts(tracts, mesh, line, surface=SurfaceTest(mesh), **clean), line


@one_blas_thread()
def reconstruct_tracts(whole: BSplineSolid, mesh, tracts, *, groups=None, shape=None, degree=(3, 3, 3),
                       clean: dict | None = None, progress=None) -> tuple[list[FibreSolid], dict]:
    """Fibre-aligned solids nested in a whole-muscle solid, from tracts (a :class:`Tracts` or a path).

    Returns ``(solids, report)``: add them with :func:`add_fibre_solids`; the report (cleaning, how the w lines
    follow the tracts, architecture from the solids and from the tracts) goes into the fit report's ``tracts``.
    """
    from ._tracts import read_tracts

    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    tr = tracts if isinstance(tracts, Tracts) else read_tracts(tracts)
    say(f"tracts: {len(tr)} read ({tr.source.get('format', '?')}, {tr.source.get('frame', '')}), median step "
        f"{tr.source.get('median_step_mm', float('nan')):.2f} mm")
    cleaned, line = tracts_for(whole, mesh, tr, **(clean or {}))
    r = cleaned.report
    why = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in r["dropped"].items() if v) or "none"
    say(f"cleaning: kept {r['kept']} of {r['read']} (dropped: {why}); {r['truncated_at_surface']} cut at the surface, "
        f"{r['extrapolated']} extrapolated to it")
    solids = fibre_solids(cleaned, whole, groups=groups, shape=shape, degree=degree, progress=say)
    report = tract_report(cleaned, solids, line=line, volume_mm3=whole.volume())
    report["time_s"] = time.perf_counter() - t0
    for fs in solids:
        a = report["architecture"]["from_solids"][fs.id]
        b = report["architecture"]["from_tracts"][fs.id]
        say(f"architecture {fs.id!r}: fibre length {a['fibre_length_mm']['mean']:.1f} mm (tracts "
            f"{b['fascicle_length_mm']['mean']:.1f}), pennation {a['pennation_line_of_action_deg']['mean']:.1f} deg "
            f"(tracts {b['pennation_line_of_action_deg']['mean']:.1f}), PCSA "
            f"{a['pcsa_mm2']['with_pennation'] / 100:.1f} cm^2 (tracts {b['pcsa_mm2']['with_pennation'] / 100:.1f})")
    return solids, report
