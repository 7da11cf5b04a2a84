// Rotation-only reverse time warp with per-scanline interpolation and optional motion blur.
// output pixel -> display ray (display fov) -> rotate into the rendered eye -> source texel.
// Defines: INTERP (0 = per-row slerp, 1 = matrix lerp), BLUR_SAMPLES (>= 1), EDGE_CLAMP (0/1).
// GL conventions throughout (gl_FragCoord.y = 0.5 is the bottom row, texture v = 0 bottom);
// warp/gpu.py flips at upload and readback.
#version 330 core

#if defined VERTEX_SHADER
void main() {
    vec2 p = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    gl_Position = vec4(p, 0.0, 1.0);
}

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;
uniform vec2 u_display_size;  // pixels
uniform vec4 u_display_tan;   // tan(left), tan(right), tan(up), tan(down)
uniform vec4 u_source_tan;
uniform vec3 u_scan;          // t = a*x + b*y + c with (x, y) = gl_FragCoord.xy - 0.5
uniform mat3 u_m0;            // source-eye-from-display-eye rotation at t = 0 (both modes)
uniform mat3 u_m1;            // INTERP 1: the same at t = 1
uniform vec4 u_axis_angle;    // INTERP 0: axis (display frame at t = 0), angle in radians
uniform float u_blur_extent;  // fraction of the warp displacement the blur samples cover
out vec4 f_color;

vec2 source_uv(vec3 ray, out bool valid) {
    valid = ray.z < 0.0;
    vec2 tan_xy = ray.xy / -ray.z;
    return (tan_xy - u_source_tan.xw) / (u_source_tan.yz - u_source_tan.xw);
}

vec4 fetch(vec2 uv, bool valid) {
#if EDGE_CLAMP
    bool inside = valid;
#else
    bool inside = valid && all(greaterThanEqual(uv, vec2(0.0))) && all(lessThanEqual(uv, vec2(1.0)));
#endif
    return inside ? texture(u_color, uv) : vec4(0.0, 0.0, 0.0, 1.0);
}

void main() {
    vec2 px = gl_FragCoord.xy - 0.5;
    float t = clamp(dot(u_scan, vec3(px, 1.0)), 0.0, 1.0);
    vec2 f = gl_FragCoord.xy / u_display_size;
    vec3 d = vec3(mix(u_display_tan.xw, u_display_tan.yz, f), -1.0);
#if INTERP == 0
    float a = t * u_axis_angle.w;
    vec3 k = u_axis_angle.xyz;
    vec3 dr = d * cos(a) + cross(k, d) * sin(a) + k * dot(k, d) * (1.0 - cos(a));
    vec3 ray = u_m0 * dr;
#else
    vec3 ray = ((1.0 - t) * u_m0 + t * u_m1) * d;
#endif
    bool valid;
    vec2 uv = source_uv(ray, valid);
#if BLUR_SAMPLES > 1
    // Samples from the warped position back toward the unwarped one (the same ray read
    // without the head motion), as in the article: the image moved along that line.
    bool valid0;
    vec2 uv0 = source_uv(d, valid0);
    vec2 step = (uv0 - uv) * (u_blur_extent / float(BLUR_SAMPLES - 1));
    vec4 acc = vec4(0.0);
    for (int i = 0; i < BLUR_SAMPLES; ++i) {
        acc += fetch(uv + float(i) * step, valid && valid0);
    }
    f_color = vec4(acc.rgb / float(BLUR_SAMPLES), 1.0);
#else
    f_color = vec4(fetch(uv, valid).rgb, 1.0);
#endif
}
#endif
