// Where the forward depth warp puts a grid corner of the source: unprojected with its depth in the
// rendered eye, re-projected into the display eye of the scanline it lands on. Shared by the
// warp's vertex stage (depth_forward.glsl) and by the pass that decides where its grid is refined
// (depth_forward_mask.glsl), so both see the same positions.
uniform sampler2D u_depth;     // R32F linear metres along -Z of the source eye, nearest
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

#include "rotate.inc.glsl"
#include "depth_corner.inc.glsl"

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

float scan_t(vec4 clip) {
    vec2 px = (clip.xy / max(clip.w, 1e-6) * 0.5 + 0.5) * u_display_size - 0.5;
    return clamp(dot(u_scan, vec3(px, 1.0)), 0.0, 1.0);
}

// The clip position of the source pixel corner `corner` (GL pixels); `outward` moves it that
// many times 8 tangent units outside the source (the clamp-to-edge ring).
vec4 project_corner(vec2 corner, vec2 outward) {
    float depth = corner_depth(corner);
    vec2 uv = corner / u_source_size;
    vec2 tan_xy = mix(u_source_tan.xw, u_source_tan.yz, uv) + outward * 8.0;
    vec3 p = depth * vec3(tan_xy, -1.0);
    vec4 clip = clip_of(to_display(p, 0.0));
    if (u_per_scanline) {
        // Two fixed-point steps: the scanline a vertex lands on sets the pose it is projected
        // with (one step leaves ~4/255 mean error for a 7 degree sweep over the frame).
        clip = clip_of(to_display(p, scan_t(clip)));
        clip = clip_of(to_display(p, scan_t(clip)));
    }
    return clip;
}
