"""OpenGL backend: moderngl on a headless EGL context (Mesa llvmpipe on CPU-only machines).

One context per (process, thread), created on first use and cached (also the failure, so that
`backend="auto"` falls back to numpy at once on machines without EGL). The projection maps OpenCV
intrinsics to clip space with the half-pixel shift (OpenCV pixel centres are integers, GL window
pixel centres sit at +0.5), and with y growing downwards so that row 0 of the framebuffer is image
row v = 0 (no flip on read-back). Antialiasing by MSAA on a float framebuffer: red = radiance,
green = camera depth z, alpha = coverage (all premultiplied; resolved by a blit). Self-shadowing by
an orthographic shadow map seen from the Sun (hardware 2x2 PCF).

The fragment shader mirrors `numpy_backend.shade` (same formulas and the same noise lattice).
"""

from __future__ import annotations

import os
import threading

import numpy as np

from .numpy_backend import (
    CREASE_MEAN,
    CRINKLE_OCTAVES,
    CRINKLE_ROT,
    NOISE_N,
    noise_lattice,
    shadow_setup,
)
from .scene import Canvas, Lighting, PreparedMesh, RenderSettings

_MAX_MATERIALS = 16

_VS = """
#version 330
uniform mat3 R;
uniform vec3 t;
uniform vec4 kx;   // fx, skew, cx + 0.5, W
uniform vec4 ky;   // fy, cy + 0.5, H, unused
uniform vec2 nf;   // near, far
in vec3 in_pos;
in vec3 in_nrm;
in float in_mat;
out vec3 v_pc;
out vec3 v_pt;
out vec3 v_nt;
flat out int v_mat;
void main() {
    vec3 pc = R * in_pos + t;
    v_pc = pc;
    v_pt = in_pos;
    v_nt = in_nrm;
    v_mat = int(in_mat + 0.5);
    float Z = pc.z;
    float xc = 2.0 * (kx.x * pc.x + kx.y * pc.y + kx.z * Z) / kx.w - Z;
    float yc = 2.0 * (ky.x * pc.y + ky.y * Z) / ky.z - Z;
    float zc = ((nf.y + nf.x) * Z - 2.0 * nf.y * nf.x) / (nf.y - nf.x);
    gl_Position = vec4(xc, yc, zc, Z);
}
"""

_FS = """
#version 330
uniform mat3 R;
uniform vec3 sun;
uniform float sun_i;
uniform float ambient;
uniform vec3 earth_dir;
uniform float earth_fill;
uniform float fx;
uniform sampler3D noise;
uniform float noise_n;
uniform float crease_mean;
uniform mat3 crot;
uniform vec3 octaves[3];
uniform sampler2DShadow smap;
uniform int use_shadow;
uniform mat3 lbasis;
uniform vec3 lcentre;
uniform float lr;
uniform float lsize;
uniform vec4 mats[32];
in vec3 v_pc;
in vec3 v_pt;
in vec3 v_nt;
flat in int v_mat;
out vec4 frag;

vec3 lnoise(vec3 s) { return texture(noise, s / noise_n).xyz; }

void main() {
    vec4 m0 = mats[2 * v_mat];
    vec4 m1 = mats[2 * v_mat + 1];
    float kd = m0.x, ks = m0.y, shin = m0.z, crinkle = m0.w;
    float cfreq = m1.x, cell = m1.y, gap = m1.z, gap_alb = m1.w;
    vec3 P = v_pc;
    vec3 V = -normalize(P);
    vec3 nt = normalize(v_nt);
    vec3 N = R * nt;
    float sh = 1.0;
    if (use_shadow == 1) {
        vec3 q = lbasis * (P - lcentre);
        vec2 uv = 0.5 + 0.5 * q.xy / lr;
        float nl = abs(dot(N, sun));
        float s = sqrt(max(1.0 - nl * nl, 0.0)) / max(nl, 0.15);
        float bias = (2.0 * lr / lsize) * (1.5 + 1.5 * min(s, 6.0));
        float dref = 0.5 - 0.5 * (q.z + bias) / (lr * 1.05);
        sh = texture(smap, vec3(uv, dref));
    }
    if (dot(N, V) < 0.0) N = -N;
    if (crinkle > 0.0) {
        vec3 s = (crot * v_pt) * cfreq;
        float foot = P.z / fx;
        vec3 nz = vec3(0.0);
        for (int k = 0; k < 3; k++) {
            vec3 o = octaves[k];
            float size_px = 1.0 / (cfreq * o.x * foot);
            float w = o.y * clamp((size_px - 2.0) / 4.0, 0.0, 1.0);
            nz += w * (abs(lnoise(s * o.x + o.z)) - crease_mean);
        }
        vec3 nzc = R * nz;
        nzc -= dot(nzc, N) * N;
        N = normalize(N + crinkle * nzc);
    }
    if (cell > 0.0) {
        vec3 an = abs(nt);
        int ax = (an.x >= an.y && an.x >= an.z) ? 0 : ((an.y >= an.z) ? 1 : 2);
        float ua = (ax == 0) ? v_pt.y : v_pt.x;
        float ub = (ax == 2) ? v_pt.y : v_pt.z;
        float fa = fract(ua / cell);
        float fb = fract(ub / cell);
        float dist = min(min(fa, 1.0 - fa), min(fb, 1.0 - fb)) * cell;
        float foot = P.z / fx;
        float line = 1.0 - smoothstep(0.5 * gap - 0.5 * foot, 0.5 * gap + 0.5 * foot + 1e-9, dist);
        float mean = min(2.0 * gap / cell, 1.0);
        float w = clamp(2.0 * foot / cell - 0.5, 0.0, 1.0);
        line = mix(line, mean, w);
        kd = mix(kd, gap_alb, line);
        ks = ks * (1.0 - line);
    }
    float NdotL = dot(N, sun);
    vec3 H = normalize(sun + V);
    float spec = ks * pow(max(dot(N, H), 0.0), shin) * clamp(NdotL * 8.0, 0.0, 1.0);
    float rad = sun_i * sh * (kd * max(NdotL, 0.0) + spec) + ambient * kd;
    rad += earth_fill * kd * max(dot(N, earth_dir), 0.0);
    frag = vec4(rad, P.z, 0.0, 1.0);
}
"""

_VS_SHADOW = """
#version 330
uniform mat3 R;
uniform vec3 t;
uniform mat3 lbasis;
uniform vec3 lcentre;
uniform float lr;
in vec3 in_pos;
void main() {
    vec3 q = lbasis * (R * in_pos + t - lcentre);
    gl_Position = vec4(q.xy / lr, -q.z / (lr * 1.05), 1.0);
}
"""

_FS_SHADOW = """
#version 330
void main() { }
"""


class _GLState:
    """Context, programs and cached GPU objects of one (process, thread)."""

    def __init__(self):
        import moderngl

        self.ctx = moderngl.create_standalone_context(backend="egl")
        ctx = self.ctx
        self.prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
        self.sprog = ctx.program(vertex_shader=_VS_SHADOW, fragment_shader=_FS_SHADOW)
        lat = noise_lattice().transpose(2, 1, 0, 3)  # GL texel (x, y, z) = lattice[x, y, z]
        self.noise = ctx.texture3d(
            (NOISE_N,) * 3, 3, np.ascontiguousarray(lat).tobytes(), dtype="f4"
        )
        self.noise.repeat_x = self.noise.repeat_y = self.noise.repeat_z = True
        self.noise.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.fbos: dict[tuple, tuple] = {}
        self.shadow: dict[int, tuple] = {}
        self.meshes: dict[int, tuple] = {}
        self.max_samples = int(ctx.max_samples)
        self.renderer = str(ctx.info.get("GL_RENDERER", "?"))
        self.earth = None  # gl_earth's programs and textures, made on first use

    def framebuffers(self, w: int, h: int, samples: int):
        """(multisample fbo, resolved fbo) of at least w x h: a cached one that fits with at
        most 25 % more pixels (resolving costs per pixel), else a new one of w x h; the least
        recently used beyond 8 is released. Render and read a (0, 0, w, h) viewport of it."""
        fits = [
            k
            for k in self.fbos
            if k[2] == samples and k[0] >= w and k[1] >= h and k[0] * k[1] <= 1.25 * w * h
        ]
        if fits:
            key = min(fits, key=lambda k: k[0] * k[1])
            f = self.fbos.pop(key)
        else:
            key = (w, h, samples)
            f = self._new_framebuffers(*key)
            while len(self.fbos) >= 8:
                for obj in self.fbos.pop(next(iter(self.fbos)))[2]:
                    obj.release()
        self.fbos[key] = f  # most recently used last
        return f[0], f[1]

    def _new_framebuffers(self, w: int, h: int, samples: int):
        ctx = self.ctx
        color = ctx.renderbuffer((w, h), 4, samples=samples, dtype="f4")
        depth = ctx.depth_renderbuffer((w, h), samples=samples)
        fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
        objs = [color, depth, fbo]
        if samples > 1:
            rcolor = ctx.renderbuffer((w, h), 4, dtype="f4")
            rfbo = ctx.framebuffer(color_attachments=[rcolor])
            objs += [rcolor, rfbo]
        else:
            rfbo = fbo
        return fbo, rfbo, objs

    def shadow_map(self, size: int):
        s = self.shadow.get(size)
        if s is None:
            import moderngl

            tex = self.ctx.depth_texture((size, size))
            tex.compare_func = "<="
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            tex.repeat_x = tex.repeat_y = False
            fbo = self.ctx.framebuffer(depth_attachment=tex)
            s = (tex, fbo)
            self.shadow[size] = s
        return s

    def mesh(self, mesh: PreparedMesh):
        m = self.meshes.get(mesh.key)
        if m is None:
            if len(self.meshes) > 8:
                for vbo, vao, svao in self.meshes.values():
                    vao.release()
                    svao.release()
                    vbo.release()
                self.meshes.clear()
            pos = mesh.vertices[mesh.triangles].reshape(-1, 3)
            nrm = mesh.corner_normals.reshape(-1, 3)
            mat = np.repeat(mesh.material_ids.astype(np.float64), 3)[:, None]
            data = np.hstack([pos, nrm, mat]).astype("f4")
            vbo = self.ctx.buffer(data.tobytes())
            vao = self.ctx.vertex_array(
                self.prog, [(vbo, "3f 3f 1f", "in_pos", "in_nrm", "in_mat")]
            )
            svao = self.ctx.vertex_array(self.sprog, [(vbo, "3f 12x 4x", "in_pos")])
            m = (vbo, vao, svao)
            self.meshes[mesh.key] = m
        return m


_STATES: dict[tuple, _GLState | BaseException] = {}
_LOCK = threading.Lock()


def _state() -> _GLState:
    key = (os.getpid(), threading.get_ident())
    with _LOCK:
        st = _STATES.get(key)
        if st is None:
            try:
                st = _GLState()
            except Exception as exc:  # noqa: BLE001 -- any failure means "no GL here"
                st = exc
            _STATES[key] = st
    if isinstance(st, BaseException):
        raise RuntimeError(f"OpenGL (EGL) context unavailable: {st}") from st
    return st


def succeeds(make) -> bool:
    """True when `make()` does not raise RuntimeError (how the GL parts say "not here")."""
    try:
        make()
        return True
    except RuntimeError:
        return False


def available() -> bool:
    """True when an EGL OpenGL 3.3 context can be created in this process/thread."""
    return succeeds(_state)


def unavailable_reason() -> str | None:
    """Why GL is unavailable (None if it is available)."""
    try:
        _state()
        return None
    except RuntimeError as exc:
        return str(exc)


def renderer_name() -> str:
    return _state().renderer


def mat3_bytes(A: np.ndarray) -> bytes:
    """Bytes of A for a GLSL mat3 uniform M such that M * v == A @ v."""
    return np.ascontiguousarray(np.asarray(A, dtype="f4").T).tobytes()


def render_target(
    mesh: PreparedMesh,
    canvas: Canvas,
    R_c_t: np.ndarray,
    t_c: np.ndarray,
    lighting: Lighting,
    settings: RenderSettings,
):
    """Radiance, coverage alpha and depth (canvas-sized float32 arrays, depth inf where empty)."""
    st = _state()
    ctx = st.ctx
    import moderngl

    names, table = settings.material_table()
    if len(names) > _MAX_MATERIALS:
        raise RuntimeError(f"the GL backend supports at most {_MAX_MATERIALS} materials")
    vbo, vao, svao = st.mesh(mesh)
    W, H = canvas.width, canvas.height
    K = canvas.K
    Vc = mesh.vertices @ R_c_t.T + t_c
    zmin, zmax = float(Vc[:, 2].min()), float(Vc[:, 2].max())
    near = max(0.5 * zmin, 1e-4)
    far = 2.0 * zmax + 1.0

    prog = st.prog
    prog["R"].write(mat3_bytes(R_c_t))
    prog["t"].value = tuple(float(x) for x in t_c)
    prog["nf"].value = (near, far)
    prog["sun"].value = tuple(float(x) for x in lighting.sun_c)
    prog["sun_i"].value = float(lighting.sun)
    prog["ambient"].value = float(lighting.ambient)
    if lighting.earth_c is not None and lighting.earth_fill > 0:
        prog["earth_dir"].value = tuple(float(x) for x in lighting.earth_c)
        prog["earth_fill"].value = float(lighting.earth_fill)
    else:
        prog["earth_dir"].value = (0.0, 0.0, 1.0)
        prog["earth_fill"].value = 0.0
    prog["fx"].value = float(K[0, 0])
    mats = np.zeros((_MAX_MATERIALS * 2, 4), dtype="f4")
    mats[: 2 * len(names)] = table.reshape(-1, 4)
    prog["mats"].write(mats.tobytes())
    prog["noise_n"].value = float(NOISE_N)
    prog["crease_mean"].value = float(CREASE_MEAN)
    prog["crot"].write(mat3_bytes(CRINKLE_ROT))
    prog["octaves"].write(np.array(CRINKLE_OCTAVES, dtype="f4").tobytes())
    st.noise.use(location=0)
    prog["noise"].value = 0

    S = int(settings.shadow_map_px)
    tex, sfbo = st.shadow_map(S)
    basis, centre, r = shadow_setup(mesh, R_c_t, t_c, lighting.sun_c)
    if settings.shadows:
        sp = st.sprog
        sp["R"].write(mat3_bytes(R_c_t))
        sp["t"].value = tuple(float(x) for x in t_c)
        sp["lbasis"].write(mat3_bytes(basis))
        sp["lcentre"].value = tuple(float(x) for x in centre)
        sp["lr"].value = float(r)
        sfbo.use()
        sfbo.viewport = (0, 0, S, S)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        sfbo.clear(depth=1.0)
        svao.render(moderngl.TRIANGLES)
    prog["use_shadow"].value = 1 if settings.shadows else 0
    prog["lbasis"].write(mat3_bytes(basis))
    prog["lcentre"].value = tuple(float(x) for x in centre)
    prog["lr"].value = float(r)
    prog["lsize"].value = float(S)
    tex.use(location=1)
    prog["smap"].value = 1

    samples = int(settings.msaa)
    samples = min(samples, st.max_samples) if samples > 1 else 0
    # render only a window around the target (sizes rounded up to 64 px so that the cached
    # framebuffers are reused): the cost of MSAA buffers scales with their size
    x = Vc[:, 0] / Vc[:, 2]
    y = Vc[:, 1] / Vc[:, 2]
    u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    v = K[1, 1] * y + K[1, 2]
    radiance = np.zeros((H, W), np.float32)
    alpha = np.zeros((H, W), np.float32)
    depth = np.full((H, W), np.inf, np.float32)
    u0, u1 = max(int(np.floor(u.min())) - 2, 0), min(int(np.ceil(u.max())) + 2, W - 1)
    v0, v1 = max(int(np.floor(v.min())) - 2, 0), min(int(np.ceil(v.max())) + 2, H - 1)
    if u1 < u0 or v1 < v0:
        return radiance, alpha, depth
    w = min(W, -(-(u1 - u0 + 1) // 64) * 64)
    h = min(H, -(-(v1 - v0 + 1) // 64) * 64)
    u0 = min(u0, W - w)
    v0 = min(v0, H - h)
    prog["kx"].value = (K[0, 0], K[0, 1], K[0, 2] - u0 + 0.5, float(w))
    prog["ky"].value = (K[1, 1], K[1, 2] - v0 + 0.5, float(h), 0.0)
    fbo, rfbo = st.framebuffers(w, h, samples)
    fbo.use()
    fbo.viewport = (0, 0, w, h)
    ctx.enable(moderngl.DEPTH_TEST)
    ctx.disable(moderngl.CULL_FACE | moderngl.BLEND)
    fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=(0, 0, w, h))
    vao.render(moderngl.TRIANGLES)
    if rfbo is not fbo:
        ctx.copy_framebuffer(rfbo, fbo)
    buf = rfbo.read(viewport=(0, 0, w, h), components=4, dtype="f4")
    buf = np.frombuffer(buf, dtype=np.float32).reshape(h, w, 4)
    a = np.clip(buf[..., 3], 0.0, 1.0)
    radiance[v0 : v0 + h, u0 : u0 + w] = buf[..., 0]
    alpha[v0 : v0 + h, u0 : u0 + w] = a
    with np.errstate(divide="ignore", invalid="ignore"):
        depth[v0 : v0 + h, u0 : u0 + w] = np.where(a > 1e-6, buf[..., 1] / a, np.inf)
    return radiance, alpha, depth
