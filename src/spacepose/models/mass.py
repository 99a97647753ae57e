"""Mass properties of a target model: the homogeneous-solid inertia that the filter's prior uses.

The navigation filter never reads the truth's inertia (docs/navigation.md, "Inertia"): its prior
comes from the model's own geometry. A closed wireframe (the bundled Tango: body + panel as one
polyhedron) is treated as a homogeneous solid and its inertia integrated exactly over its
triangulated surface (trimesh's divergence-theorem mass properties); an open wireframe falls
back to the homogeneous box of its vertices' bounding box. Antennae are neglected. Only the
shape of the tensor matters to torque-free dynamics (it is scale-free), so the unit mass is used.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .wireframe import Wireframe

__all__ = ["box_inertia_unit", "model_inertia"]


def box_inertia_unit(size_m) -> np.ndarray:
    """Inertia (3, 3) of a homogeneous box of unit mass and edges ``size_m`` (x, y, z) [m]."""
    a, b, c = (float(s) for s in size_m)
    return np.diag([b * b + c * c, a * a + c * c, a * a + b * b]) / 12.0


def model_inertia(model: Wireframe) -> tuple[np.ndarray, str]:
    """(inertia (3, 3) in the model frame T about the solid's centroid, unit mass; how it was
    obtained: "closed mesh" or "bounding box")."""
    v = np.asarray(model.vertices, dtype=float)
    if len(v) < 4:
        raise InputError(f"model {model.name!r} has {len(v)} vertices: no inertia can be derived")
    if model.is_closed:
        try:
            import trimesh

            tm = trimesh.Trimesh(v, np.asarray(model.face_triangles[0]), process=False)
            if tm.is_volume and tm.volume > 0:
                tm.density = 1.0 / tm.volume
                J = np.asarray(tm.moment_inertia, dtype=float)
                return 0.5 * (J + J.T), "closed mesh"
        except Exception:  # noqa: BLE001 - trimesh raises many types; fall back to the box
            pass
    used = np.unique(np.asarray(model.edges)[np.asarray(model.edge_radius) <= 0])
    v = v[used] if len(used) >= 4 else v  # the bounding box of the body, not of the antennae
    size = v.max(axis=0) - v.min(axis=0)
    if np.sum(size > 1e-9) < 2:
        raise InputError(f"model {model.name!r} is degenerate (extent {size.tolist()} m)")
    return box_inertia_unit(np.maximum(size, 1e-3 * size.max())), "bounding box"
