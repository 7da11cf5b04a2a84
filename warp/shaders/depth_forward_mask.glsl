// Where the forward depth warp refines its grid: one fragment per coarse cell (gl_FragCoord.xy =
// the cell, in the grids' own GL orientation), 1.0 when drawing the cell with its two coarse
// triangles would put one of its fine grid corners more than u_tolerance display pixels away
// from where the fine grid puts it (depth edges, curved surfaces, strong per-scanline sweeps),
// or a corner lands behind the display eye. The positions are the warp's own
// (depth_forward_project.inc.glsl).
#version 330 core

#if defined VERTEX_SHADER
#include "fullscreen_vertex.inc.glsl"

#elif defined FRAGMENT_SHADER
uniform float u_cell;          // fine cell, source pixels
uniform int u_ratio;           // fine cells per coarse cell side
uniform float u_tolerance;     // display pixels
out vec4 f_mask;

#include "depth_forward_project.inc.glsl"

bool behind;

vec2 px_at(ivec2 fine) {
    vec4 clip = project_corner(min(vec2(fine) * u_cell, u_source_size), vec2(0.0));
    behind = behind || clip.w <= 1e-6;
    return (clip.xy / max(clip.w, 1e-6) * 0.5 + 0.5) * u_display_size;
}

void main() {
    behind = false;
    ivec2 c0 = ivec2(gl_FragCoord.xy) * u_ratio;   // the cell's first fine corner
    vec2 p00 = px_at(c0), p10 = px_at(c0 + ivec2(u_ratio, 0));
    vec2 p01 = px_at(c0 + ivec2(0, u_ratio)), p11 = px_at(c0 + ivec2(u_ratio));
    float worst = 0.0;
    for (int j = 0; j <= u_ratio; ++j) {
        for (int i = 0; i <= u_ratio; ++i) {
            vec2 f = vec2(i, j) / float(u_ratio);
            // the coarse cell's two triangles: (00, 10, 11) and (00, 11, 01)
            vec2 tri = f.x >= f.y ? p00 + f.x * (p10 - p00) + f.y * (p11 - p10)
                                  : p00 + f.y * (p01 - p00) + f.x * (p11 - p01);
            worst = max(worst, length(px_at(c0 + ivec2(i, j)) - tri));
        }
    }
    f_mask = vec4(worst > u_tolerance || behind ? 1.0 : 0.0, 0.0, 0.0, 1.0);
}
#endif
