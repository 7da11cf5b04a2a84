// The triangle that covers the viewport, for draws of 3 vertices without attributes
// (warp.gpu.fullscreen_vao): vertex 0, 1, 2 -> NDC (-1,-1), (3,-1), (-1,3). One triangle
// instead of two avoids shading the pixels along a quad's diagonal twice.
vec2 fullscreen_triangle_ndc() {
    return vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
}
