// Reverse positional warp with depth: per display pixel, march along the display ray, i.e.
// along its epipolar line in the source image, for the first point where the ray passes behind
// the source depth; refine by bisection. If the crossing is a depth edge (the ray slipped
// behind a foreground silhouette: a disocclusion), take the background side of the edge.
// Defines: STEPS (most linear search steps), REFINE (bisection steps), EDGE_CLAMP (0/1),
// MAX_DEPTH_M (float: depth treated as infinite).
// The ray is parametrised by w = 1 / (depth along the display eye's -Z): w = 1/near .. 0 (the
// point at infinity, where the warp is the rotation-only one). GL conventions (v = 0 bottom).
#version 330 core

#if defined VERTEX_SHADER
#include "fullscreen_vertex.inc.glsl"

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;
uniform sampler2D u_depth;     // R32F linear metres along -Z of the source eye, nearest
uniform vec2 u_display_size;   // pixels
uniform vec4 u_display_tan;    // tan(left), tan(right), tan(up), tan(down)
uniform vec4 u_source_tan;
uniform vec3 u_scan;           // t = a*x + b*y + c with (x, y) = gl_FragCoord.xy - 0.5
uniform mat3 u_m0;             // source-eye-from-display-eye rotation at t = 0
uniform vec4 u_axis_angle;     // display rotation from t = 0 to t = 1 (axis in t = 0 frame, radians)
uniform vec3 u_c0;             // display eye position in the source eye frame at t = 0, metres
uniform vec3 u_c1;
uniform float u_w_near;        // 1 / nearest depth searched, 1/metres
uniform float u_edge_ratio;    // relative depth jump (and ray-behind-surface gap) that makes a crossing a depth edge
uniform float u_edge_step;     // how far past a depth edge the background is read, source texels
uniform float u_step_px;       // linear search step along the epipolar segment, source pixels
out vec4 f_color;

vec3 g_c;    // display eye in the source frame, this pixel's scanline
vec3 g_ray;  // display ray direction in the source frame (display z = -1)

struct Probe {
    vec2 uv;
    float f;        // ray depth - surface depth (source eye), metres; < 0: ray in front
    float surface;  // surface depth there
    bool inside;    // the probe lands on the source image (always true with EDGE_CLAMP)
};

Probe probe(float w) {
    Probe p;
    vec3 h = g_c * w + g_ray;  // the ray point times w (homogeneous)
    float z = -h.z;            // > 0 in front of the source eye
    p.inside = z > 0.0;
    vec2 tan_xy = h.xy / max(z, 1e-9);
    p.uv = (tan_xy - u_source_tan.xw) / (u_source_tan.yz - u_source_tan.xw);
#if EDGE_CLAMP
    p.uv = clamp(p.uv, vec2(0.0), vec2(1.0));
#else
    p.inside = p.inside && all(greaterThanEqual(p.uv, vec2(0.0))) && all(lessThanEqual(p.uv, vec2(1.0)));
#endif
    float d = texture(u_depth, p.uv).r;
    // Depth without data (0, negative, NaN, inf) counts as far away, like the forward warp.
    p.surface = (d > 0.0 && d < MAX_DEPTH_M) ? d : MAX_DEPTH_M;
    float ray_depth = w > 0.0 ? z / w : 1e30;  // the far end is behind every surface
    // Off the image there is no surface: count the ray as in front, so the search goes on.
    p.f = (p.inside && z > 0.0) ? ray_depth - p.surface : -1.0;
    return p;
}

#include "rotate.inc.glsl"

void main() {
    vec2 px = gl_FragCoord.xy - 0.5;
    float t = clamp(dot(u_scan, vec3(px, 1.0)), 0.0, 1.0);
    vec2 fr = gl_FragCoord.xy / u_display_size;
    vec3 d = vec3(mix(u_display_tan.xw, u_display_tan.yz, fr), -1.0);
    g_ray = u_m0 * rotate(d, u_axis_angle.xyz, t * u_axis_angle.w);
    g_c = mix(u_c0, u_c1, t);

    // Linear search from near (w = w_near) to infinity (w = 0), in steps of about u_step_px
    // source pixels along the epipolar segment, at most STEPS of them.
    float w_front = u_w_near;
    Probe front = probe(w_front);
    Probe back = front;
    float w_back = w_front;
    bool hit = front.f >= 0.0;
    vec2 texels = vec2(textureSize(u_depth, 0));
    vec2 epipolar_px = (probe(0.0).uv - front.uv) * texels;  // near end -> far end, source pixels
    int steps = int(clamp(ceil(length(epipolar_px) / u_step_px), 1.0, float(STEPS)));
    for (int i = 1; i <= steps && !hit; ++i) {
        w_back = u_w_near * (1.0 - float(i) / float(steps));
        back = probe(w_back);
        if (back.f >= 0.0) {
            hit = true;
        } else {
            front = back;
            w_front = w_back;
        }
    }
    if (!hit) {
        f_color = vec4(0.0, 0.0, 0.0, 1.0);  // the ray leaves the source image: no source
        return;
    }
    if (w_back == w_front) {  // already behind a surface at the near limit
        f_color = vec4(texture(u_color, back.uv).rgb, 1.0);
        return;
    }
    for (int i = 0; i < REFINE; ++i) {
        float w_mid = 0.5 * (w_front + w_back);
        Probe mid = probe(w_mid);
        if (mid.f >= 0.0) {
            back = mid;
            w_back = w_mid;
        } else {
            front = mid;
            w_front = w_mid;
        }
    }
    vec2 uv;
    bool jump = front.surface - back.surface > u_edge_ratio * back.surface;
    if ((jump && back.f > u_edge_ratio * back.surface) || !front.inside) {
        // The ray went from in front of a far surface to behind a much nearer one without
        // meeting either: a depth edge. Fill from the far (background) side.
        // Step a little further into the background, away from the edge texels (whose colour
        // is blended with the foreground), against the direction the ray's image moves.
        vec2 away = length(epipolar_px) > 0.5 ? normalize(epipolar_px) / texels : vec2(0.0);
        uv = front.inside ? front.uv - u_edge_step * away : back.uv;
    } else {
        float s = front.f / (front.f - back.f);  // linear estimate of the crossing
        uv = mix(front.uv, back.uv, clamp(s, 0.0, 1.0));
    }
    f_color = vec4(texture(u_color, uv).rgb, 1.0);
}
#endif
