// Plain textured copy: the floor any warp is measured against (bench) and the orientation
// probe of the tests. Colour is read and written in linear light (sRGB texture + sRGB target).
#version 330 core

#if defined VERTEX_SHADER
#include "fullscreen_triangle.inc.glsl"
noperspective out vec2 v_uv;
void main() {
    // One triangle that covers the viewport: (-1,-1), (3,-1), (-1,3).
    vec2 p = fullscreen_triangle_ndc();
    v_uv = 0.5 * p + 0.5;
    gl_Position = vec4(p, 0.0, 1.0);
}

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;
noperspective in vec2 v_uv;
out vec4 f_color;
void main() {
    f_color = texture(u_color, v_uv);
}
#endif
