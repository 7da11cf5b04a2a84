// Near-field layer (hands, a weapon): its own eye buffer, warped rotation-only with the rotation
// from its render pose to the display pose clamped in angle, alpha-blended over the warped scene.
// Per-scanline: scanline t uses m0 * Rot(axis, t * angle) as the rotation warp does.
// Defines: none. GL conventions (v = 0 bottom); warp/gpu.py flips at upload and readback.
#version 330 core

#if defined VERTEX_SHADER
#include "fullscreen_vertex.inc.glsl"

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;    // premultiplied alpha: alpha 0 where the layer has nothing
uniform vec2 u_display_size;
uniform vec4 u_display_tan;   // tan(left), tan(right), tan(up), tan(down)
uniform vec4 u_source_tan;
uniform vec3 u_scan;          // t = a*x + b*y + c with (x, y) = gl_FragCoord.xy - 0.5
uniform mat3 u_m0;            // layer-eye-from-display-eye rotation at t = 0 (already clamped)
uniform vec4 u_axis_angle;    // rotation from t = 0 to t = 1 (axis in t = 0 frame, radians)
out vec4 f_color;

#include "rotate.inc.glsl"

void main() {
    vec2 px = gl_FragCoord.xy - 0.5;
    float t = clamp(dot(u_scan, vec3(px, 1.0)), 0.0, 1.0);
    vec2 f = gl_FragCoord.xy / u_display_size;
    vec3 d = vec3(mix(u_display_tan.xw, u_display_tan.yz, f), -1.0);
    vec3 ray = u_m0 * rotate(d, u_axis_angle.xyz, t * u_axis_angle.w);
    vec2 uv = (ray.xy / -ray.z - u_source_tan.xw) / (u_source_tan.yz - u_source_tan.xw);
    bool inside = ray.z < 0.0 && all(greaterThanEqual(uv, vec2(0.0))) && all(lessThanEqual(uv, vec2(1.0)));
    f_color = inside ? texture(u_color, uv) : vec4(0.0);
}
#endif
