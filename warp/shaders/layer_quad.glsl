// Head-locked quad layer: a textured quad given in the display eye's own space, projected with
// the display fov and alpha-blended over the warped image. No pose enters, so it stays fixed.
// Colour is read and written in linear light (sRGB texture, sRGB target); the texture holds
// premultiplied alpha (warp/layers.py converts), blended with ONE, ONE_MINUS_SRC_ALPHA.
#version 330 core

#if defined VERTEX_SHADER
uniform mat4 u_projection;  // clip from eye (display fov)
in vec3 in_position;        // eye space, metres
in vec2 in_uv;              // GL texture coordinates (v = 0 bottom)
out vec2 v_uv;
void main() {
    v_uv = in_uv;
    gl_Position = u_projection * vec4(in_position, 1.0);
}

#elif defined FRAGMENT_SHADER
uniform sampler2D u_color;
uniform float u_opacity;
in vec2 v_uv;
out vec4 f_color;
void main() {
    vec4 c = texture(u_color, v_uv);
    f_color = c * u_opacity;
}
#endif
