// Rotation-only reverse time warp with per-scanline interpolation and optional motion blur.
// output pixel -> display ray (display fov) -> rotate into the rendered eye -> source texel.
//
// A rotation maps display rays to source rays linearly, so every term of the warp that does
// not depend on the scanline is a linear function of the pixel position: the vertex shader
// evaluates those terms at the corners of one covering triangle and the rasteriser
// interpolates them exactly (noperspective). Per pixel only the scanline's weights remain:
//   lerp  (INTERP 1): q = qa + t * qb                      with qa = H(M0 d), qb = H((M1 - M0) d)
//   slerp (INTERP 0): q = qa + sin(t*angle) * qb + (1 - cos(t*angle)) * qc,
//                     qa = H(M0 d), qb = H(M0 (k x d)), qc = H(M0 (k (k.d) - d))   (Rodrigues)
// where H(ray) is the homogeneous source texture coordinate and t the scanline fraction.
// sin(t*angle) and 1 - cos(t*angle) are Taylor polynomials in t with SLERP_TERMS + 1 terms
// each, their coefficients (powers of the angle over factorials) computed on the CPU, the
// term count chosen from the angle so that the truncation error stays below float precision: a few
// multiply-adds instead of sin and cos per pixel.
//
// Defines: INTERP (0 slerp, 1 lerp), SLERP_TERMS (>= 1), BLUR_SAMPLES (>= 1), EDGE_CLAMP (0/1).
// GL conventions throughout (GL row 0 is the bottom, texture v = 0 bottom); warp/gpu.py flips
// at upload and read-back.
#version 330 core

#if defined VERTEX_SHADER
#include "fullscreen_triangle.inc.glsl"
uniform vec4 u_display_tan;   // tan(left), tan(right), tan(up), tan(down)
uniform vec4 u_source_tan;
uniform mat3 u_m0;            // source-eye-from-display-eye rotation at t = 0 (both modes)
uniform mat3 u_m1;            // INTERP 1: the same at t = 1
uniform vec3 u_axis;          // INTERP 0: rotation axis from the first to the last scanline
noperspective out vec3 v_qa;
noperspective out vec3 v_qb;
noperspective out vec3 v_qc;
#if BLUR_SAMPLES > 1
noperspective out vec3 v_q0;  // the unrotated ray
#endif

vec3 H(vec3 ray) {  // (u * w, v * w, w) with w = -ray.z: linear in the ray
    float w = -ray.z;
    return vec3((ray.x - u_source_tan.x * w) / (u_source_tan.y - u_source_tan.x),
                (ray.y - u_source_tan.w * w) / (u_source_tan.z - u_source_tan.w), w);
}

void main() {
    vec2 p = fullscreen_triangle_ndc();
    vec2 f = 0.5 * p + 0.5;
    vec3 d = vec3(mix(u_display_tan.xw, u_display_tan.yz, f), -1.0);
    v_qa = H(u_m0 * d);
#if INTERP == 0
    v_qb = H(u_m0 * cross(u_axis, d));
    v_qc = H(u_m0 * (u_axis * dot(u_axis, d) - d));
#else
    v_qb = H((u_m1 - u_m0) * d);
    v_qc = vec3(0.0);
#endif
#if BLUR_SAMPLES > 1
    v_q0 = H(d);
#endif
    gl_Position = vec4(p, 0.0, 1.0);
}

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;
uniform vec3 u_scan;          // t = a*x + b*y + c with (x, y) = gl_FragCoord.xy - 0.5
uniform float u_sin_c[SLERP_TERMS + 1];  // INTERP 0: sin(t*angle) = t * sum_k c_k t^(2k)
uniform float u_cos_c[SLERP_TERMS + 1];  // INTERP 0: 1 - cos(t*angle) = t^2 * sum_k c_k t^(2k)
uniform float u_blur_extent;  // fraction of the warp displacement the blur samples cover
noperspective in vec3 v_qa;
noperspective in vec3 v_qb;
noperspective in vec3 v_qc;
#if BLUR_SAMPLES > 1
noperspective in vec3 v_q0;
#endif
out vec4 f_color;

vec3 fetch(vec2 uv, float valid) {
#if EDGE_CLAMP
    return texture(u_color, uv).rgb * valid;
#else
    vec2 inside = step(vec2(0.0), uv) * step(uv, vec2(1.0));
    return texture(u_color, uv).rgb * (valid * inside.x * inside.y);
#endif
}

void main() {
    float t = dot(u_scan, vec3(gl_FragCoord.xy - 0.5, 1.0));
#if INTERP == 0
    float t2 = t * t;
    float s = u_sin_c[SLERP_TERMS];
    float c = u_cos_c[SLERP_TERMS];
    for (int k = SLERP_TERMS - 1; k >= 0; --k) {
        s = u_sin_c[k] + t2 * s;
        c = u_cos_c[k] + t2 * c;
    }
    vec3 q = v_qa + (t * s) * v_qb + (t2 * c) * v_qc;
#else
    vec3 q = v_qa + t * v_qb;
#endif
    float valid = step(1e-30, q.z);  // the ray points ahead of the rendered eye
    vec2 uv = q.xy / q.z;
#if BLUR_SAMPLES > 1
    // Samples from the warped position back toward the unwarped one (the same display ray
    // read without the head motion), as in the article: the image moved along that line.
    vec2 step_uv = (v_q0.xy / v_q0.z - uv) * (u_blur_extent / float(BLUR_SAMPLES - 1));
    vec3 acc = vec3(0.0);
    for (int i = 0; i < BLUR_SAMPLES; ++i) {
        acc += fetch(uv + float(i) * step_uv, valid);
    }
    f_color = vec4(acc / float(BLUR_SAMPLES), 1.0);
#else
    f_color = vec4(fetch(uv, valid), 1.0);
#endif
}
#endif
