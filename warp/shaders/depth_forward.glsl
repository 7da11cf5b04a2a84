// Forward positional warp with depth: a grid of triangles over the source image, one vertex per
// cell corner; each vertex is unprojected with its depth in the rendered eye and re-projected
// into the display eye of its own scanline; the depth test resolves overlaps.
// No vertex buffer: the grid position comes from gl_VertexID, triangles from an index buffer.
// Defines: EDGE_CLAMP (0/1: an extra ring of vertices far outside the source that drags the
// edge texels outward, i.e. clamp to edge), MAX_DEPTH_M (float: depth treated as infinite). GL conventions (v = 0 bottom row); warp/gpu.py flips.
#version 330 core

#if defined VERTEX_SHADER
uniform sampler2D u_depth;     // R32F linear metres along -Z of the source eye, nearest
uniform ivec2 u_grid;          // vertices per row and per column (ring included)
uniform int u_ring;            // 1 with EDGE_CLAMP, else 0
uniform float u_cell;          // cell size, source pixels
uniform vec2 u_source_size;    // pixels
uniform vec4 u_source_tan;     // tan(left), tan(right), tan(up), tan(down)
uniform vec4 u_display_tan;
uniform vec2 u_display_size;   // pixels
uniform vec3 u_scan;           // t = a*x + b*y + c with (x, y) GL pixel indices of the display
uniform mat3 u_m0;             // source-eye-from-display-eye rotation at t = 0 (its transpose
                               // is display-from-source)
uniform vec4 u_axis_angle;     // display rotation from t = 0 to t = 1: axis (t = 0 frame), radians
uniform vec3 u_c0;             // display eye position in the source eye frame at t = 0, metres
uniform vec3 u_c1;             // ... at t = 1
uniform vec2 u_clip;           // near, far of the display projection, metres
uniform bool u_per_scanline;   // false when the first and last scanline share one pose
// The source position, interpolated screen-linearly (the warp is piecewise affine between
// vertices: exact for the identity). Done by hand as (uv * w, w) with perspective-correct
// interpolation, because llvmpipe's `noperspective` gives NaN on some triangles.
out vec3 v_uvw;

#include "rotate.inc.glsl"

// The point p (source eye frame) in the display eye of scan fraction t.
vec3 to_display(vec3 p, float t) {
    vec3 q = (p - mix(u_c0, u_c1, t)) * u_m0;  // row-vector product: transpose(u_m0) * (p - c)
    // display-from-source = Rot(axis, t*angle)^T * m0^T; t = 0 (one pose) needs no rotation.
    return t == 0.0 ? q : rotate(q, u_axis_angle.xyz, -t * u_axis_angle.w);
}

vec4 clip_of(vec3 q) {
    vec2 tl = u_display_tan.xw;
    vec2 span = u_display_tan.yz - tl;
    float n = u_clip.x, f = u_clip.y;
    // Asymmetric-frustum projection written out: x_ndc = (2 tan - (l + r)) / (r - l), w = -z.
    vec2 xy = (2.0 * q.xy + (2.0 * tl + span) * q.z) / span;
    float z = -(f + n) / (f - n) * q.z - 2.0 * f * n / (f - n);
    return vec4(xy, z, -q.z);
}

// Depth without data (0, negative, NaN, inf: a sky, a hole in a captured map) counts as far
// away (MAX_DEPTH_M), where the warp is the rotation-only one.
float usable(float d) {
    return (d > 0.0 && d < MAX_DEPTH_M) ? d : MAX_DEPTH_M;
}

float scan_t(vec4 clip) {
    vec2 px = (clip.xy / max(clip.w, 1e-6) * 0.5 + 0.5) * u_display_size - 0.5;
    return clamp(dot(u_scan, vec3(px, 1.0)), 0.0, 1.0);
}

void main() {
    ivec2 g = ivec2(gl_VertexID % u_grid.x, gl_VertexID / u_grid.x) - ivec2(u_ring);
    ivec2 cells = u_grid - 1 - 2 * u_ring;
    ivec2 gc = clamp(g, ivec2(0), cells);
    vec2 corner = min(vec2(gc) * u_cell, u_source_size);  // pixel-corner position, GL pixels
    // Depth at a cell corner from its 4 texels: their mean on a continuous surface, the nearest
    // (foreground) across a depth edge, so silhouettes are not pulled into the background.
    ivec2 hi = ivec2(u_source_size) - 1;
    ivec2 ci = ivec2(corner);
    float d00 = usable(texelFetch(u_depth, clamp(ci - 1, ivec2(0), hi), 0).r);
    float d10 = usable(texelFetch(u_depth, clamp(ci - ivec2(0, 1), ivec2(0), hi), 0).r);
    float d01 = usable(texelFetch(u_depth, clamp(ci - ivec2(1, 0), ivec2(0), hi), 0).r);
    float d11 = usable(texelFetch(u_depth, clamp(ci, ivec2(0), hi), 0).r);
    float dmin = min(min(d00, d10), min(d01, d11));
    float dmax = max(max(d00, d10), max(d01, d11));
    float depth = (dmax - dmin) < 0.05 * dmin ? 0.25 * (d00 + d10 + d01 + d11) : dmin;

    vec2 uv = corner / u_source_size;
    vec2 tan_xy = mix(u_source_tan.xw, u_source_tan.yz, uv);
#if EDGE_CLAMP
    // Ring vertices sit far outside the source (same depth and texel as the edge vertex).
    tan_xy += vec2(g - gc) * 8.0;
#endif
    vec3 p = depth * vec3(tan_xy, -1.0);

    vec4 clip = clip_of(to_display(p, 0.0));
    if (u_per_scanline) {
        // Two fixed-point steps: the scanline a vertex lands on sets the pose it is projected
        // with (one step leaves ~4/255 mean error for a 7 degree sweep over the frame).
        clip = clip_of(to_display(p, scan_t(clip)));
        clip = clip_of(to_display(p, scan_t(clip)));
    }
    gl_Position = clip;
    v_uvw = vec3(uv * clip.w, clip.w);
}

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;
in vec3 v_uvw;
out vec4 f_color;
void main() {
    f_color = vec4(texture(u_color, v_uvw.xy / v_uvw.z).rgb, 1.0);
}
#endif
