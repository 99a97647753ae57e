"""Scene description for the renderers: materials, lighting, settings, and the prepared mesh.

Everything is in the camera frame `c` of docs/conventions.md (z boresight, x right, y down) unless a
name says otherwise. Radiance is in "Sun units": a white Lambertian surface (albedo 1) facing the
Sun has radiance 1; `RenderSettings.exposure` scales radiance to a fraction of the sensor full well.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import InputError, as_array, check_fields
from ..rotations import dcm_from_quat

MATERIAL_NAMES = ("body", "mli", "panel", "antenna")


@dataclass(frozen=True)
class Material:
    """Diffuse + Blinn-Phong surface.

    albedo: diffuse reflectance in [0, 1]; specular: peak specular reflectance; shininess:
    Blinn-Phong exponent; crinkle: amplitude of the normal perturbation of crinkled foil (0 = flat)
    with folds of `crinkle_scale_m` (plus octaves 4x larger and 2.63x smaller); cell_m > 0 draws a
    solar-cell grid of that pitch with gaps of `cell_gap_m` and gap albedo `cell_gap_albedo` (the
    gaps are lighter than the cells, as on Tango's panel).
    """

    albedo: float
    specular: float = 0.0
    shininess: float = 20.0
    crinkle: float = 0.0
    crinkle_scale_m: float = 0.03
    cell_m: float = 0.0
    cell_gap_m: float = 0.004
    cell_gap_albedo: float = 0.3

    def __post_init__(self):
        check_fields(
            self,
            ("albedo", "specular", "shininess", "crinkle", "crinkle_scale_m", "cell_m"),
            "Material",
        )
        if self.crinkle_scale_m <= 0:
            raise InputError("Material.crinkle_scale_m must be > 0")

    def as_row(self) -> list[float]:
        """The 8 numbers the shaders use, in a fixed order."""
        return [
            self.albedo,
            self.specular,
            self.shininess,
            self.crinkle,
            1.0 / self.crinkle_scale_m,
            self.cell_m,
            self.cell_gap_m,
            self.cell_gap_albedo,
        ]


def default_materials() -> dict[str, Material]:
    """Tango-like materials (spacepose.models.MATERIALS): dark structure, bright crinkled MLI /
    white paint, dark glossy solar panel with a cell grid, bright antennae."""
    return {
        "body": Material(albedo=0.3, specular=0.15, shininess=12.0),
        "mli": Material(
            albedo=0.55, specular=0.7, shininess=60.0, crinkle=0.7, crinkle_scale_m=0.03
        ),
        "panel": Material(
            albedo=0.04,
            specular=0.35,
            shininess=150.0,
            cell_m=0.05,
            cell_gap_m=0.004,
            cell_gap_albedo=0.16,
        ),
        "antenna": Material(albedo=0.55, specular=0.35, shininess=30.0),
    }


@dataclass(frozen=True)
class Lighting:
    """Light sources in the camera frame.

    sun_c: unit vector from the scene towards the Sun; sun: Sun irradiance (1 = Sun units);
    ambient: uniform ambient radiance factor (multiplied by the albedo); earth_c: unit vector
    towards the Earth centre or None; earth_fill: Lambertian fill light from the Earth's albedo.
    """

    sun_c: np.ndarray
    sun: float = 1.0
    ambient: float = 0.004
    earth_c: np.ndarray | None = None
    earth_fill: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "sun_c", unit_vector(self.sun_c, "sun_c"))
        if self.earth_c is not None:
            object.__setattr__(self, "earth_c", unit_vector(self.earth_c, "earth_c"))
        check_fields(self, ("sun", "ambient", "earth_fill"), "Lighting")


@dataclass(frozen=True)
class SensorModel:
    """Camera sensor: see `spacepose.render.sensor.apply_sensor`.

    full_well_e: electrons at exposure-scaled radiance 1 (= 255 DN before the offset);
    read_noise_e: Gaussian read noise (electrons, 1 sigma); dark_offset_dn: black level (DN);
    psf_sigma_px: Gaussian optical blur (px, 0 = none); gamma: output encoding exponent
    (1 = linear).
    photon_noise / read_noise switch the noise terms (both off gives a deterministic image).
    """

    full_well_e: float = 12000.0
    read_noise_e: float = 45.0
    dark_offset_dn: float = 3.0
    psf_sigma_px: float = 0.6
    gamma: float = 1.0
    photon_noise: bool = True
    read_noise: bool = True

    def __post_init__(self):
        check_fields(
            self,
            ("full_well_e", "read_noise_e", "dark_offset_dn", "psf_sigma_px", "gamma"),
            "SensorModel",
        )
        if self.full_well_e <= 0 or self.gamma <= 0:
            raise InputError("SensorModel.full_well_e and gamma must be > 0")


@dataclass(frozen=True)
class RenderSettings:
    """How to render: materials, lighting levels, exposure, antialiasing, shadows, sensor.

    exposure: multiplies radiance before the sensor (1 = radiance 1 fills the well);
    ambient: ambient factor (Lighting.ambient); earth_fill: strength of the Earth-albedo fill light
    when an EarthView is given (scaled by the lit fraction of the Earth seen from the target);
    shadows: self-shadowing (shadow map); shadow_map_px: its resolution (GL; numpy uses half);
    msaa: GL multisample count (0/1 = off); supersample: numpy backend samples per pixel axis;
    distortion_margin_px: extra border of the undistorted canvas when the camera has distortion;
    earth_resolution: scale of the grid the Earth is shaded on (0.5 = 2x2 pixels, upsampled; its
    limb is always placed per pixel);
    sensor: the SensorModel, or None for the noiseless, unblurred 8-bit image of exposure*radiance.
    """

    materials: dict[str, Material] = field(default_factory=default_materials)
    exposure: float = 1.6
    ambient: float = 0.02
    earth_fill: float = 0.25
    shadows: bool = True
    shadow_map_px: int = 1024
    msaa: int = 4
    supersample: int = 2
    distortion_margin_px: int = 4
    earth_resolution: float = 0.5
    sensor: SensorModel | None = field(default_factory=SensorModel)

    def __post_init__(self):
        check_fields(self, ("exposure", "ambient", "earth_fill"), "RenderSettings")
        if not isinstance(self.materials, dict) or not self.materials:
            raise InputError("RenderSettings.materials must be a non-empty dict name -> Material")
        for k, m in self.materials.items():
            if not isinstance(m, Material):
                raise InputError(f"RenderSettings.materials['{k}'] must be a Material")
        if int(self.supersample) < 1 or int(self.supersample) > 4:
            raise InputError("RenderSettings.supersample must be 1..4")
        if int(self.shadow_map_px) < 64:
            raise InputError("RenderSettings.shadow_map_px must be >= 64")
        if not 0.0 < float(self.earth_resolution) <= 1.0:
            raise InputError("RenderSettings.earth_resolution must be in (0, 1]")
        if int(self.msaa) < 0 or int(self.distortion_margin_px) < 0:
            raise InputError("RenderSettings.msaa and distortion_margin_px must be >= 0")

    def material_table(self) -> tuple[list[str], np.ndarray]:
        """(names, (M, 8) float32 rows of Material.as_row) in a fixed order."""
        names = list(self.materials)
        return names, np.array([self.materials[n].as_row() for n in names], dtype=np.float32)


def unit_vector(v, name: str) -> np.ndarray:
    """v/|v| as a (3,) float array; InputError if non-finite, wrong shape or zero length."""
    a = as_array(v, (3,), name)
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise InputError(f"{name} has zero length; give a direction (it is normalised)")
    return a / n


def pose_rotation(q_c_t) -> np.ndarray:
    """R_c_t of a (near) unit quaternion; |q| must be within 1e-3 of 1 (it is then normalised)."""
    q = as_array(q_c_t, (4,), "q_c_t")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise InputError(f"q_c_t must be a unit quaternion, got |q| = {n:.6g}")
    return dcm_from_quat(q / n)


# --------------------------------------------------------------------------------------------
# Prepared mesh
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PreparedMesh:
    """A mesh as the backends need it (target frame, float64): checked once per render call.

    vertices (V,3), triangles (F,3) int32, material_ids (F,) int32 into the settings' table,
    face_normals (F,3) unit (zero for degenerate faces), vertex_normals (V,3) or None (flat shading
    unless the mesh gives per-vertex normals), radius about `centre` (bounding sphere).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    material_ids: np.ndarray
    face_normals: np.ndarray
    vertex_normals: np.ndarray | None
    centre: np.ndarray
    radius: float
    name: str
    key: int

    @property
    def corner_normals(self) -> np.ndarray:
        """(F,3,3) normal at each triangle corner (vertex normals if given, else the face's)."""
        if self.vertex_normals is None:
            return np.repeat(self.face_normals[:, None, :], 3, axis=1)
        return self.vertex_normals[self.triangles]


_PREPARED: dict[tuple, PreparedMesh] = {}


def prepare_mesh(mesh, material_names: list[str]) -> PreparedMesh:
    """Validate `mesh` (an object with `vertices`, `triangles`, optional `materials`, `normals`,
    `name`) and turn it into a PreparedMesh. The result is cached by content."""
    if mesh is None or not hasattr(mesh, "vertices") or not hasattr(mesh, "triangles"):
        raise InputError("mesh must have 'vertices' (V,3) and 'triangles' (F,3) (spacepose Mesh)")
    try:
        V = np.asarray(mesh.vertices, dtype=float)
        F = np.asarray(mesh.triangles)
    except (TypeError, ValueError) as exc:
        raise InputError(f"mesh arrays are not numeric: {exc}") from exc
    if V.size == 0 or F.size == 0:
        raise InputError(
            f"mesh is empty ({len(V)} vertices, {len(F)} triangles): nothing to render"
        )
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"mesh.vertices must have shape (V, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise InputError(
            f"mesh.triangles must be integers of shape (F, 3), got {F.shape} {F.dtype}"
        )
    if not np.all(np.isfinite(V)):
        raise InputError("mesh.vertices contains non-finite values")
    if F.min() < 0 or F.max() >= len(V):
        raise InputError("mesh.triangles index vertices that do not exist")
    mats = getattr(mesh, "materials", None)
    name = str(getattr(mesh, "name", "mesh"))
    mats_t = tuple(str(m) for m in mats) if mats is not None else None
    normals = getattr(mesh, "normals", None)
    key_src = (V.tobytes(), F.astype(np.int64).tobytes(), mats_t, tuple(material_names))
    if normals is not None:
        normals = np.asarray(normals, dtype=float)
        key_src += (normals.tobytes(),)
    key = hash(key_src)
    cached = _PREPARED.get((key, name))
    if cached is not None:
        return cached

    F = F.astype(np.int32)
    if mats_t is None:
        if "body" not in material_names:
            raise InputError("mesh has no materials and the materials table has no 'body'")
        mids = np.full(len(F), material_names.index("body"), dtype=np.int32)
    else:
        if len(mats_t) != len(F):
            raise InputError(
                f"mesh.materials must name one material per triangle ({len(F)}), got {len(mats_t)}"
            )
        lut = {n: i for i, n in enumerate(material_names)}
        unknown = sorted(set(mats_t) - set(lut))
        if unknown:
            raise InputError(
                f"mesh uses materials {unknown} that RenderSettings.materials does not define "
                f"(known: {material_names})"
            )
        mids = np.array([lut[m] for m in mats_t], dtype=np.int32)

    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    fn = np.cross(e1, e2)
    ln = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.where(ln > 0, fn / np.where(ln > 0, ln, 1.0), 0.0)
    vn = None
    if normals is not None and normals.shape == (len(F), 3):
        # per-face normals given: orient the computed normals like them (keeps outward sides)
        flip = np.sum(fn * normals, axis=1) < 0
        fn[flip] *= -1.0
    elif normals is not None and normals.shape == (len(V), 3) and np.all(np.isfinite(normals)):
        n = np.linalg.norm(normals, axis=1, keepdims=True)
        vn = np.where(n > 0, normals / np.where(n > 0, n, 1.0), 0.0)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    radius = float(np.max(np.linalg.norm(V - centre, axis=1)))
    pm = PreparedMesh(
        vertices=V,
        triangles=F,
        material_ids=mids,
        face_normals=fn,
        vertex_normals=vn,
        centre=centre,
        radius=max(radius, 1e-6),
        name=name,
        key=key,
    )
    if len(_PREPARED) > 16:
        _PREPARED.clear()
    _PREPARED[(key, name)] = pm
    return pm


# --------------------------------------------------------------------------------------------
# Undistorted canvas for cameras with lens distortion
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Canvas:
    """The ideal pinhole image the backends render (OpenCV pixel convention).

    K, width, height: intrinsics and size; map_x, map_y: float32 (H_out, W_out) canvas coordinates
    of each output pixel (None when the camera has no distortion and canvas == output).
    """

    K: np.ndarray
    width: int
    height: int
    map_x: np.ndarray | None
    map_y: np.ndarray | None


_CANVAS: dict[tuple, Canvas] = {}
_RAYS: dict[tuple, np.ndarray] = {}


def _camera_key(camera: Camera, extra=()) -> tuple:
    return (camera.K.tobytes(), camera.dist.tobytes(), camera.width, camera.height, *extra)


def output_pixel_grid(width: int, height: int) -> np.ndarray:
    """(H*W, 2) pixel centres (u, v), row-major."""
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    return np.column_stack([u.ravel(), v.ravel()])


def camera_rays(camera: Camera) -> np.ndarray:
    """(H, W, 3) float32 unit rays of every output pixel (distortion removed); cached."""
    key = _camera_key(camera)
    rays = _RAYS.get(key)
    if rays is None:
        xy = camera.normalized(output_pixel_grid(camera.width, camera.height))
        r = np.column_stack([xy, np.ones(len(xy))])
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        rays = r.reshape(camera.height, camera.width, 3).astype(np.float32)
        if len(_RAYS) > 8:
            _RAYS.clear()
        _RAYS[key] = rays
    return rays


def make_canvas(camera: Camera, margin_px: int) -> Canvas:
    """The canvas for `camera`: the camera itself without distortion; otherwise a pinhole image
    with the same fx, fy, skew that covers the undistorted footprint of every output pixel plus
    `margin_px`, and the remap tables output -> canvas (exact: cv2.undistortPoints per pixel)."""
    key = _camera_key(camera, (margin_px,))
    c = _CANVAS.get(key)
    if c is not None:
        return c
    if not camera.has_distortion:
        c = Canvas(camera.K.copy(), camera.width, camera.height, None, None)
    else:
        xy = camera.normalized(output_pixel_grid(camera.width, camera.height))
        K = camera.K.copy()
        uv = np.column_stack([xy, np.ones(len(xy))]) @ K.T[:, :2]
        umin, vmin = np.floor(uv.min(axis=0)) - margin_px
        umax, vmax = np.ceil(uv.max(axis=0)) + margin_px
        K[0, 2] -= umin
        K[1, 2] -= vmin
        w, h = int(umax - umin) + 1, int(vmax - vmin) + 1
        if w * h > 16 * camera.width * camera.height:
            raise InputError(
                "camera distortion is too strong to render through an undistorted canvas "
                f"({w}x{h} px for a {camera.width}x{camera.height} image)"
            )
        mx = (uv[:, 0] - umin).reshape(camera.height, camera.width).astype(np.float32)
        my = (uv[:, 1] - vmin).reshape(camera.height, camera.width).astype(np.float32)
        c = Canvas(K, w, h, mx, my)
    if len(_CANVAS) > 8:
        _CANVAS.clear()
    _CANVAS[key] = c
    return c


def check_pose(mesh: PreparedMesh, R_c_t: np.ndarray, t_c: np.ndarray) -> np.ndarray:
    """Camera-frame vertices (V,3); InputError if the target is behind or crosses the camera."""
    if t_c[2] <= 0:
        raise InputError(
            f"target centre is behind the camera (t_c z = {t_c[2]:.4g} m <= 0); the camera looks "
            "along +z"
        )
    Vc = mesh.vertices @ R_c_t.T + t_c
    zmin = float(Vc[:, 2].min())
    if zmin <= 1e-3:
        raise InputError(
            f"the target reaches behind the camera plane (nearest vertex z = {zmin:.4g} m); "
            "move it further away"
        )
    return Vc
