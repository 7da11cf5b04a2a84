// Multiplies the bound display target by a gain interpolated per scanline (the warp-age fade).
// Drawn with blending ZERO, SRC_COLOR, so the product happens in linear light on the sRGB target.
#version 330 core

#if defined VERTEX_SHADER
#include "fullscreen_vertex.inc.glsl"

#elif defined FRAGMENT_SHADER
uniform vec3 u_scan;   // t = a*x + b*y + c, see warp/scan.py
uniform vec2 u_t_range; // scan fractions the two gains belong to (0, 1 for a whole frame)
uniform vec2 u_gain;    // gain at u_t_range.x and at u_t_range.y
out vec4 f_color;
void main() {
    float t = dot(u_scan, vec3(gl_FragCoord.xy - 0.5, 1.0));
    float span = u_t_range.y - u_t_range.x;
    float s = span > 0.0 ? clamp((t - u_t_range.x) / span, 0.0, 1.0) : 0.0;
    f_color = vec4(vec3(mix(u_gain.x, u_gain.y, s)), 1.0);
}
#endif
