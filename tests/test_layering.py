"""Import layering (docs/architecture in README): math -> models -> simulation/vision/render ->
navigation -> analysis -> CLI. A module may import only its own layer or lower ones."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "src" / "spacepose"

LAYER = {
    "errors": 0,
    "rotations": 0,
    "orbits": 1,
    "camera": 1,
    "validation": 1,
    "io_atomic": 0,
    "lines": 1,
    "models": 2,
    "simulation": 3,
    "vision": 3,
    "render": 3,
    "navigation": 4,
    "analysis": 5,
    "cli": 6,
    "cli_campaign": 6,
    "cli_images": 6,
    "__init__": 0,
}


def _top(module_path: Path) -> str:
    rel = module_path.relative_to(PKG)
    return rel.parts[0].removesuffix(".py")


def _imported_tops(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    pkg_parts = path.relative_to(PKG).parts[:-1]
    tops = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(pkg_parts[: len(pkg_parts) - (node.level - 1)])
                mod = base + (node.module.split(".") if node.module else [])
                if mod:
                    tops.add(mod[0])
                else:
                    tops.update(a.name for a in node.names)
            elif node.module and node.module.startswith("spacepose."):
                tops.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("spacepose."):
                    tops.add(a.name.split(".")[1])
    return tops


def test_no_module_imports_a_higher_layer():
    bad = []
    for path in PKG.rglob("*.py"):
        top = _top(path)
        assert top in LAYER, f"{path}: add its package to the layer table"
        for dep in _imported_tops(path) - {top}:
            if dep in LAYER and LAYER[dep] > LAYER[top]:
                bad.append(f"{path.relative_to(PKG)} imports {dep}")
    assert not bad, "layering violations:\n" + "\n".join(bad)


def _imported_modules(path: Path) -> set[str]:
    """spacepose modules (dotted, relative to the package) imported by the file."""
    tree = ast.parse(path.read_text())
    pkg_parts = path.relative_to(PKG).parts[:-1]
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = list(pkg_parts[: len(pkg_parts) - (node.level - 1)])
            mods.add(".".join(base + (node.module.split(".") if node.module else [])))
    return mods


def test_image_loop_parts_import_only_their_inputs():
    """The pipeline of the image loop (issue 13): the track manager is pure (errors only), the
    tracker sees no simulation (no truth) and no navigation, the camera feed no vision."""
    allowed = {
        "navigation/track_manager.py": {"errors"},
        "vision/tracker.py": {"camera", "errors", "models", "rotations"}
        | {"vision.edges", "vision.line_detection", "vision.outline", "vision.pose_init"}
        | {"vision.snooping", "vision.tracking"}
        | {"vision.verify"},
        "simulation/camera_feed.py": {"camera", "errors", "orbits", "render", "rotations"},
    }
    for rel, ok in allowed.items():
        got = _imported_modules(PKG / rel)
        assert got <= ok, f"{rel} imports {sorted(got - ok)}"
    assert LAYER["simulation"] < LAYER["navigation"] < LAYER["analysis"]
