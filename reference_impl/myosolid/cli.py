"""The ``myosolid`` command line.

Exit codes: 0 success; 1 the input was refused (a clear message with a stable
code is printed); 2 usage error or internal failure.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ._errors import MyosolidError

__all__ = ["main", "build_parser"]


def _cmd_demo(args: argparse.Namespace) -> int:
    """Build a cylinder muscle, deform it, report volume and certificate, write meshes."""
    from ._shapes import cylinder
    from ._tessellate import BoundaryTessellation

    out = Path(args.output)
    t0 = time.perf_counter()
    say = print
    solid = cylinder(radius=20.0, length=200.0, shape=(4, 12, 10), degree=3)
    say(f"built a cylinder solid: {solid.shape[0]}x{solid.shape[1]}x{solid.shape[2]} control points, "
        f"degree {solid.degree}, radius 20 mm, length 200 mm")
    v0 = solid.volume()
    say(f"  exact volume {v0 / 1000:.3f} cm^3 (a circle of 20 mm radius would give {np.pi * 400 * 200 / 1000:.3f})")
    cert = solid.jacobian_certificate()
    say(f"  det J certificate: {cert.status} (lower bound {cert.lower_bound:.3g} of the mean)")

    # Deform: bulge the belly outwards and bend the distal end, through the tessellation's
    # incremental update (only the vertices each control point touches are recomputed).
    tess = BoundaryTessellation(solid, (8, 48, 64))
    cp = solid.control_points
    moved = 0
    touched = set()
    for k in range(1, solid.shape[2] - 1):
        belly = np.sin(np.pi * k / (solid.shape[2] - 1))
        bend = 15.0 * (k / (solid.shape[2] - 1)) ** 2
        for i in range(solid.shape[0]):
            for j in range(solid.shape[1]):
                p = cp[i, j, k].copy()
                p[:2] *= 1.0 + 0.25 * belly * (i / (solid.shape[0] - 1))
                p[0] += bend
                touched.update(tess.move_control_point((i, j, k), p).tolist())
                moved += 1
    deformed = tess.current_solid()
    v1 = deformed.volume()
    say(f"deformed it: moved {moved} control points (belly +25 %, distal bend 15 mm); "
        f"{len(touched)} of {tess.params.shape[0]} mesh vertices updated incrementally")
    say(f"  exact volume {v1 / 1000:.3f} cm^3 ({100 * (v1 / v0 - 1):+.1f} %); "
        f"certificate: {deformed.jacobian_certificate().status}")
    mesh = tess.mesh()
    say(f"  boundary mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, watertight "
        f"{mesh.is_watertight}, mesh volume {mesh.volume / 1000:.3f} cm^3")
    from ._atomic import atomic_write_bytes
    for name, m in (("cylinder.stl", solid.boundary_mesh((8, 48, 64))), ("deformed.stl", mesh)):
        path = atomic_write_bytes(out / name, m.export(file_type="stl"))
        say(f"wrote {path}")
    say(f"done in {time.perf_counter() - t0:.2f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="myosolid",
        description="Myosolid: deformable muscle models built from B-spline solids (units: mm).")
    from ._version import __version__
    parser.add_argument("--version", action="version", version=f"myosolid {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("demo", help="build, deform and mesh a cylinder muscle; print what was done",
                       description=_cmd_demo.__doc__)
    p.add_argument("-o", "--output", default="build/demo", help="folder for the meshes (default: build/demo)")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except MyosolidError as exc:
        print(f"myosolid: error [{exc.code}]: {exc.args[0]}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("myosolid: interrupted", file=sys.stderr)
        return 2
    except Exception as exc:  # pragma: no cover - reported, never a traceback
        print(f"myosolid: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
