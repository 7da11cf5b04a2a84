// Forward positional warp with depth: a grid of triangles over the source image, one vertex per
// cell corner; each vertex is unprojected with its depth in the rendered eye and re-projected
// into the display eye of its own scanline; the depth test resolves overlaps. The same program
// draws the coarse grid and the fine one (u_grid, u_cell): see warp/depth_forward.py.
// No vertex buffer: the grid position comes from gl_VertexID, triangles from an index buffer.
// Defines: EDGE_CLAMP (0/1: an extra ring of vertices far outside the source that drags the
// edge texels outward, i.e. clamp to edge), MAX_DEPTH_M (float: depth treated as infinite). GL conventions (v = 0 bottom row); warp/gpu.py flips.
#version 330 core

#if defined VERTEX_SHADER
uniform ivec2 u_grid;          // vertices per row and per column (ring included)
uniform int u_ring;            // 1 with EDGE_CLAMP, else 0
uniform float u_cell;          // cell size, source pixels
uniform bool u_push_back;      // draw at the back (the crack filler under refined cells)
// The source position, interpolated screen-linearly (the warp is piecewise affine between
// vertices: exact for the identity). Done by hand as (uv * w, w) with perspective-correct
// interpolation, because llvmpipe's `noperspective` gives NaN on some triangles.
out vec3 v_uvw;

#include "depth_forward_project.inc.glsl"

void main() {
    ivec2 g = ivec2(gl_VertexID % u_grid.x, gl_VertexID / u_grid.x) - ivec2(u_ring);
    ivec2 cells = u_grid - 1 - 2 * u_ring;
    ivec2 gc = clamp(g, ivec2(0), cells);
    vec2 corner = min(vec2(gc) * u_cell, u_source_size);  // pixel-corner position, GL pixels
#if EDGE_CLAMP
    // Ring vertices sit far outside the source (same depth and texel as the edge vertex).
    vec4 clip = project_corner(corner, vec2(g - gc));
#else
    vec4 clip = project_corner(corner, vec2(0.0));
#endif
    // crack filler (the coarse cells under a refined region): just in front of the far plane,
    // so any refined triangle wins the depth test and the filler shows only in the hairline
    // gaps where a refined edge meets a coarse one
    if (u_push_back) clip.z = 0.999999 * clip.w;
    gl_Position = clip;
    v_uvw = vec3(corner / u_source_size * clip.w, clip.w);
}

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;
in vec3 v_uvw;
out vec4 f_color;
void main() {
    f_color = vec4(texture(u_color, v_uvw.xy / v_uvw.z).rgb, 1.0);
}
#endif
