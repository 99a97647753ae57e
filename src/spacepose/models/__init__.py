"""Target models: wireframes (edges + faces), render meshes, bundled Tango models, visibility.

    from spacepose.models import load_wireframe, visible_segments
    model = load_wireframe("tango")            # or "tango-speed", a JSON file, an STL/OBJ
    vis = visible_segments(model, R_c_t, t_c, camera)

Frames and geometry of the bundled models: docs/models.md.
"""

from .builtin import tango, tango_speed, write_bundled
from .visibility import (
    VisibleSegments,
    lit_edges,
    silhouette_offset,
    visible_segments,
    visible_segments_recent,
)
from .wireframe import (
    BUNDLED_MODELS,
    MATERIALS,
    Mesh,
    Wireframe,
    load_mesh,
    load_wireframe,
    save_mesh,
    save_wireframe,
    wireframe_from_mesh,
)

__all__ = [
    "BUNDLED_MODELS",
    "MATERIALS",
    "Mesh",
    "VisibleSegments",
    "Wireframe",
    "load_mesh",
    "load_wireframe",
    "save_mesh",
    "save_wireframe",
    "lit_edges",
    "silhouette_offset",
    "tango",
    "tango_speed",
    "visible_segments",
    "visible_segments_recent",
    "wireframe_from_mesh",
    "write_bundled",
]
