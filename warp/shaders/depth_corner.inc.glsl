// The depth of a grid corner of the forward depth warp, shared by its vertex stage and by the
// pass that decides where its grid is refined (depth_forward_mask.glsl).
// Needs: uniform sampler2D u_depth (R32F linear metres, nearest), uniform vec2 u_source_size,
// and MAX_DEPTH_M defined.

// Depth without data (0, negative, NaN, inf: a sky, a hole in a captured map) counts as far
// away (MAX_DEPTH_M), where the warp is the rotation-only one.
float usable(float d) {
    return (d > 0.0 && d < MAX_DEPTH_M) ? d : MAX_DEPTH_M;
}

// Depth at the pixel corner `corner` (GL pixels, v = 0 bottom) from its 4 texels: their mean on a
// continuous surface, the nearest (foreground) across a depth edge, so silhouettes are not pulled
// into the background.
float corner_depth(vec2 corner) {
    ivec2 hi = ivec2(u_source_size) - 1;
    ivec2 ci = ivec2(corner);
    float d00 = usable(texelFetch(u_depth, clamp(ci - 1, ivec2(0), hi), 0).r);
    float d10 = usable(texelFetch(u_depth, clamp(ci - ivec2(0, 1), ivec2(0), hi), 0).r);
    float d01 = usable(texelFetch(u_depth, clamp(ci - ivec2(1, 0), ivec2(0), hi), 0).r);
    float d11 = usable(texelFetch(u_depth, clamp(ci, ivec2(0), hi), 0).r);
    float dmin = min(min(d00, d10), min(d01, d11));
    float dmax = max(max(d00, d10), max(d01, d11));
    return (dmax - dmin) < 0.05 * dmin ? 0.25 * (d00 + d10 + d01 + d11) : dmin;
}
