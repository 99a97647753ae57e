"""The Earth on the OpenGL context: `earth.shade_terms` as a fragment shader.

Full-screen passes over the shading grid (the camera scaled by `resolution`) cast each pixel's
ray (a texture of the real, distorted rays of the camera) against the sphere: exact on the limb,
no mesh. They evaluate what costs in numpy: latitude/longitude, the ground and cloud textures, the
triplanar detail from an explicit mip chain (stored pre-scaled by 1.15^level so that one
trilinear fetch per plane is `earth._triplanar`'s tent between two levels), glint, haze and the
sky glow, and returns (cloud field, surface radiance without and per unit of cloud relief,
glow). llvmpipe (software GL) executes both sides of every branch, but skips pixel blocks that
fail an early depth test: a first pass writes, as depth, the set of triplanar planes each pixel
uses (a plane's weight is zero where |n_i| <= 0.5), then one program per set shades only the
pixels of its set (depth test EQUAL) with only its texture fetches: mostly one plane of three,
the same sums. The rest is the numpy code of `earth.render_earth_with`, shared by both
backends: the blurred cloud relief, the bilinear upsampling, the per-pixel analytic limb coverage.

The programs, the textures (uploaded once) and the framebuffer are cached on the GL state of the
(process, thread). The formulas are those of earth.py (kept in step by hand;
tests/test_render.py renders both and compares).
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..errors import InputError
from . import gl_backend
from .earth import (
    ATM_SCALE_HEIGHT_KM,
    CLOUD_LAYERS,
    GROUND_LAYERS,
    TILE_N,
    EarthView,
    cloud_map,
    cloud_threshold,
    detail_tile,
    earth_frame,
    ground_texture,
    render_earth_with,
)
from .scene import camera_rays

_VS = """
#version 330
uniform float depth;  // window depth of the pass (its plane set / 8)
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(2.0 * p - 1.0, 2.0 * depth - 1.0, 1.0);
}
"""

_HEAD = """
uniform sampler2D rays;
uniform sampler2D ground;
uniform sampler2D clouds;
uniform sampler2D tile;
uniform mat3 A;
uniform vec3 o;
uniform vec3 se;
uniform float c0;
uniform float re_km;
uniform float fx;
uniform float th;
uniform float cloud_on;
uniform float albedo_scale;
uniform float atm;
uniform float scale_height_km;
uniform float top;
// per detail layer: cos(rot) / period, sin(rot) / period, (offset + 0.5) / N, log2(period / N) + 1
uniform vec4 lay[3];
uniform float lamp[3];
out vec4 frag;
const float PI = 3.14159265358979;

// the ray of the pixel against the unit sphere (ECEF, Earth radii): direction d, b = d.o,
// distance t to the hit (or to the closest approach of a miss), that point p and its normal n
void cast_ray(out vec3 d, out float b, out float t, out vec3 p, out vec3 n) {
    vec3 r = texelFetch(rays, ivec2(gl_FragCoord.xy), 0).xyz;
    d = A * r;
    b = dot(d, o);
    float disc = b * b - c0;
    t = max(-b - sqrt(max(disc, 0.0)), 0.0);
    p = o + t * d;
    n = p * (1.0 / length(p));
}

// triplanar weights before normalisation: a plane is used where |n_i| > 0.5
vec3 plane_weights(vec3 n) {
    vec3 w3 = max(abs(n) - 0.5, 0.0);
    return w3 * w3;
}
"""

# pass 1: the set of planes each pixel uses, as its depth (1..7) / 8
_FS_PLANES = (
    "#version 330\n"
    + _HEAD
    + """
void main() {
    vec3 d, p, n;
    float b, t;
    cast_ray(d, b, t, p, n);
    vec3 w3 = plane_weights(n);
    int code = (w3.x > 0.0 ? 1 : 0) + (w3.y > 0.0 ? 2 : 0) + (w3.z > 0.0 ? 4 : 0);
    gl_FragDepth = float(code) / 8.0;
    frag = vec4(uintBitsToFloat(0x7fc00000u));  // NaN until a set's program shades the pixel
}
"""
)

# pass 2, once per plane set PLANES (depth test EQUAL: each pixel shaded once, with its planes)
_FS_SHADE = (
    _HEAD
    + """
float triplanar(int l, vec3 w3, vec3 pos, float lf) {
    // the mip levels are stored pre-scaled by 1.15^level: one trilinear fetch per plane blends
    // the two levels of the footprint like earth._triplanar's tent; beyond the last level the
    // detail fades out
    vec4 L = lay[l];
    float lod = clamp(lf - L.w, 0.0, top + 1.0);
    float fade = lamp[l] * min(top + 1.0 - lod, 1.0);
    vec2 uv0 = vec2(pos.y * L.x - pos.z * L.y, pos.y * L.y + pos.z * L.x) + L.z;
    vec2 uv1 = vec2(pos.z * L.x - pos.x * L.y, pos.z * L.y + pos.x * L.x) + L.z;
    vec2 uv2 = vec2(pos.x * L.x - pos.y * L.y, pos.x * L.y + pos.y * L.x) + L.z;
    float s = 0.0;
#if (PLANES & 1) != 0
    s += w3.x * textureLod(tile, fract(uv0), lod).r;
#endif
#if (PLANES & 2) != 0
    s += w3.y * textureLod(tile, fract(uv1), lod).r;
#endif
#if (PLANES & 4) != 0
    s += w3.z * textureLod(tile, fract(uv2), lod).r;
#endif
    return fade * s;
}

float sstep(float e0, float e1, float x) {
    float t = clamp((x - e0) / (e1 - e0), 0.0, 1.0);
    return t * t * (3.0 - 2.0 * t);
}

void main() {
    vec3 d, p, n;
    float b, t;
    cast_ray(d, b, t, p, n);
    float pn = length(p);
    bool toward = b < 0.0;
    float lat = asin(clamp(n.z, -1.0, 1.0));
    float lon = atan(n.y, n.x);
    vec2 guv = vec2((lon + PI) / (2.0 * PI), (0.5 * PI - lat) / PI);
    vec2 gs = texture(ground, guv).rg;
    float albedo = gs.r, ocean = gs.g;
    float cbase = texture(clouds, guv).r;
    float mu = max(-dot(d, n), 0.02);
    float lf = log2(max(t * re_km / fx / mu, 1e-6));
    vec3 pos = n * re_km;
    vec3 w3 = plane_weights(n);
    w3 /= max(w3.x + w3.y + w3.z, 1e-12);
    float cdet = triplanar(0, w3, pos, lf) + triplanar(1, w3, pos, lf);
    float gdet = triplanar(2, w3, pos, lf);
    float val = cbase + 0.6 * cdet;
    float cov = cloud_on * sstep(th - 0.12, th + 0.2, val);
    float thick = sstep(th, th + 1.2, val);
    float land = 1.0 - ocean;
    float ground_alb = albedo * (1.0 + 0.35 * land * clamp(gdet, -2.0, 2.0));
    float cloud_alb = 0.32 + 0.33 * thick;
    float mu0 = dot(n, se);
    float lit = max(mu0, 0.0);
    // surface radiance = s0 + s1 * relief (the relief needs the blurred field: later passes)
    float s0 = (ground_alb + (cloud_alb - ground_alb) * cov) * albedo_scale * lit;
    float s1 = cloud_alb * cov * albedo_scale * lit;
    vec3 hv = se - d;
    float hn2 = max(dot(hv, hv), 1e-18);
    float nh = dot(n, hv);
    float nh2 = clamp(nh * nh / hn2, 1e-6, 1.0);
    float glint = 0.05 * exp((nh2 - 1.0) / (nh2 * 0.02)) / max(nh2 * nh2, 1e-3);
    s0 += glint * ocean * (1.0 - cov) * (mu0 > 0.0 ? 1.0 : 0.0) * albedo_scale;
    float dusk = sstep(-0.12, 0.25, mu0) * (0.35 + 0.65 * lit);
    if (atm > 0.0) {
        float trans = exp(-0.12 * atm / mu);
        s0 = s0 * trans + 0.22 * atm * (1.0 - trans) * dusk;
        s1 *= trans;
    }
    float h_km = (pn - 1.0) * re_km;
    float glow = 0.22 * atm * exp(-max(h_km, 0.0) / scale_height_km) * dusk;
    if (!toward) { s0 = 0.0; s1 = 0.0; glow = 0.0; }
    frag = vec4(val, s0, s1, glow);
}
"""
)


def _camera_key(camera: Camera) -> tuple:
    return (camera.K.tobytes(), camera.dist.tobytes(), camera.width, camera.height)


class _EarthGL:
    """Program, textures and framebuffers of the GL Earth on one GL state."""

    def __init__(self, ctx):
        self.ctx = ctx
        srcs = {0: _FS_PLANES} | {
            k: f"#version 330\n#define PLANES {k}\n{_FS_SHADE}" for k in range(1, 8)
        }
        self.progs = {
            k: ctx.program(vertex_shader=_VS, fragment_shader=fs) for k, fs in srcs.items()
        }
        self.vaos = {k: ctx.vertex_array(p, []) for k, p in self.progs.items()}
        self.textures: dict[tuple, object] = {}
        self.targets: dict[tuple, tuple] = {}
        self.tile = self._tile()
        self.sorted = True  # the plane-set passes work on this driver

    def _texture(self, key, make):
        tex = self.textures.get(key)
        if tex is None:
            if len(self.textures) > 24:  # many cameras or seeds: start again
                for t in self.textures.values():
                    t.release()
                self.textures.clear()
            tex = make()
            self.textures[key] = tex
        return tex

    def _tile(self):
        """The detail tile with its box-filtered mip chain (levels as `earth.detail_tile`)."""
        import moderngl

        pyr = detail_tile()
        tex = self.ctx.texture((TILE_N, TILE_N), 1, pyr[0].tobytes(), dtype="f4")
        tex.build_mipmaps(0, len(pyr) - 1)
        for level, a in enumerate(pyr[1:], start=1):
            tex.write((a * np.float32(1.15**level)).tobytes(), level=level)
        tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        tex.repeat_x = tex.repeat_y = True
        return tex

    def _image(self, a: np.ndarray, dtype: str):
        """A linear-filtered, repeating texture of a (h, w) or (h, w, c) array."""
        import moderngl

        h, w = a.shape[:2]
        comps = 1 if a.ndim == 2 else a.shape[2]
        tex = self.ctx.texture((w, h), comps, np.ascontiguousarray(a).tobytes(), dtype=dtype)
        tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        tex.repeat_x = tex.repeat_y = True
        return tex

    def ground(self, view: EarthView):
        g, use_bm = ground_texture(view)
        key = ("ground", "bluemarble") if use_bm else ("ground", view.seed)
        return self._texture(key, lambda: self._image(g, "nu2" if g.dtype == np.uint16 else "f4"))

    def clouds(self, view: EarthView):
        return self._texture(
            ("clouds", view.seed), lambda: self._image(cloud_map(view.seed)[0], "f4")
        )

    def rays(self, camera: Camera):
        """The unit rays of the pixels of `camera` (distortion included) as an RGB32F texture."""

        def make():
            r = camera_rays(camera)
            return self.ctx.texture((camera.width, camera.height), 3, r.tobytes(), dtype="f4")

        return self._texture(("rays", *_camera_key(camera)), make)

    def target(self, w: int, h: int):
        """An RGBA32F framebuffer of w x h with a depth buffer, cached by size."""
        fbo = self.targets.get((w, h))
        if fbo is None:
            if len(self.targets) > 8:
                for f in self.targets.values():
                    for obj in (*f.color_attachments, f.depth_attachment, f):
                        obj.release()
                self.targets.clear()
            fbo = self.ctx.framebuffer(
                color_attachments=[self.ctx.renderbuffer((w, h), 4, dtype="f4")],
                depth_attachment=self.ctx.depth_renderbuffer((w, h)),
            )
            self.targets[(w, h)] = fbo
        return fbo


def _earth_gl() -> _EarthGL:
    """The GL Earth of this (process, thread)'s GL state, created on first use (a failure, e.g.
    a driver that cannot compile the shader, is cached and raised as RuntimeError)."""
    st = gl_backend._state()
    e = getattr(st, "earth", None)
    if e is None:
        try:
            e = _EarthGL(st.ctx)
        except Exception as exc:  # noqa: BLE001 -- any failure means "numpy Earth here"
            e = exc
        st.earth = e
    if isinstance(e, BaseException):
        raise RuntimeError(f"GL Earth unavailable: {e}") from e
    return e


def available() -> bool:
    """True when the Earth can be drawn on this (process, thread)'s GL context."""
    return gl_backend.succeeds(_earth_gl)


def _layer_uniforms():
    """(lay (3,4), amp (3,)) of the cloud then ground detail layers (see the shader)."""
    rows, amps = [], []
    for period, rot, off, amp in CLOUD_LAYERS + GROUND_LAYERS:
        rows.append(
            [
                np.cos(rot) / period,
                np.sin(rot) / period,
                (off + 0.5) / TILE_N,
                np.log2(period / TILE_N) + 1.0,
            ]
        )
        amps.append(amp)
    if len(rows) != 3:
        raise InputError("the GL Earth shader has two cloud and one ground detail layer")
    return np.array(rows, "f4"), np.array(amps, "f4")


def _run(e: _EarthGL, k: int, textures: dict, uniforms: dict):
    """One full-screen pass of program k (0: the plane sets, 1..7: shading) at depth k / 8."""
    prog = e.progs[k]
    for unit, (uname, tex) in enumerate(textures.items()):
        if prog.get(uname, None) is not None:
            tex.use(location=unit)
            prog[uname].value = unit
    for uname, v in {**uniforms, "depth": k / 8.0}.items():
        u = prog.get(uname, None)
        if u is None:
            continue
        if isinstance(v, bytes):
            u.write(v)
        else:
            u.value = v
    e.vaos[k].render(vertices=3)


def _shade_uniforms(view: EarthView, lo: Camera, s_c: np.ndarray) -> dict:
    A, o, se, c0 = earth_frame(view, s_c)
    lay, amp = _layer_uniforms()
    return {
        "A": gl_backend.mat3_bytes(A),
        "o": tuple(float(x) for x in o),
        "se": tuple(float(x) for x in se),
        "c0": c0,
        "re_km": view.radius_m / 1000.0,
        "fx": lo.fx,
        "th": cloud_threshold(view),
        "cloud_on": 1.0 if view.cloud_cover > 0 else 0.0,
        "albedo_scale": float(view.albedo_scale),
        "atm": float(view.atmosphere),
        "scale_height_km": ATM_SCALE_HEIGHT_KM,
        "top": float(len(detail_tile()) - 1),
        "lay": lay.tobytes(),
        "lamp": amp.tobytes(),
    }


def _read(fbo, w: int, h: int) -> np.ndarray:
    return np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(h, w, 4)


def _shade_sorted(e: _EarthGL, fbo, tex: dict, uni: dict) -> np.ndarray | None:
    """The shading, pixels sorted by plane set (see the module doc); None if a pixel was left."""
    ctx = e.ctx
    w, h = fbo.size
    fbo.depth_mask = True
    fbo.use()
    ctx.depth_func = "1"
    _run(e, 0, tex, uni)
    fbo.depth_mask = False
    fbo.use()
    ctx.depth_func = "=="
    for k in range(1, 8):
        _run(e, k, tex, uni)
    ctx.depth_func = "<"
    fbo.depth_mask = True
    buf = _read(fbo, w, h)
    return None if np.isnan(buf[..., 0]).any() else buf


def _shade_gl(view: EarthView, lo: Camera, s_c: np.ndarray):
    """`earth.shade_terms` on the GL context: (val, s0, s1, glow) (h, w) float32 each."""
    import moderngl

    e = _earth_gl()
    ctx = e.ctx
    ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
    ctx.enable(moderngl.DEPTH_TEST)
    w, h = lo.width, lo.height
    fbo = e.target(w, h)
    tex = {"rays": e.rays(lo), "ground": e.ground(view), "clouds": e.clouds(view), "tile": e.tile}
    uni = _shade_uniforms(view, lo, s_c)
    fbo.use()
    fbo.viewport = (0, 0, w, h)
    buf = _shade_sorted(e, fbo, tex, uni) if e.sorted else None
    if buf is None:  # a pixel no set program shaded (a driver's depth precision): one pass
        e.sorted = False
        ctx.disable(moderngl.DEPTH_TEST)
        _run(e, 7, tex, uni)
        buf = _read(fbo, w, h)
    return tuple(np.ascontiguousarray(buf[..., i]) for i in range(4))


def render_earth(
    view: EarthView, camera: Camera, sun_c, resolution: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """`earth.render_earth` shaded on the GL context: radiance and coverage (H,W) float32."""
    return render_earth_with(_shade_gl, view, camera, sun_c, resolution)
