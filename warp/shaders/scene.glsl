// The test scene (warp/scene.py): boxes with a box-filtered checker, lit by a fixed light.
// Nothing depends on the eye position except the projection, so every view is ground truth
// for every other. Compiled three times: DEPTH_PASS=0 writes linear-light colour (into an sRGB
// multisample target), DEPTH_PASS=1 writes linear depth in metres along -Z (into R32F),
// RESOLVE_PASS=1 resolves the multisample colour (the mean of its samples in linear light,
// written through GL_FRAMEBUFFER_SRGB) with one full-screen triangle: on llvmpipe a shader
// resolve costs a fraction of glBlitFramebuffer's.
#version 330 core

#if RESOLVE_PASS
#if defined VERTEX_SHADER
void main() {
    vec2 p = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    gl_Position = vec4(p, 0.0, 1.0);
}
#elif defined FRAGMENT_SHADER
uniform sampler2DMS u_msaa;  // sRGB: texelFetch decodes each sample to linear light
uniform int u_samples;
out vec4 f_out;
void main() {
    ivec2 at = ivec2(gl_FragCoord.xy);
    vec4 sum = vec4(0.0);
    for (int i = 0; i < u_samples; ++i) sum += texelFetch(u_msaa, at, i);
    f_out = sum / float(u_samples);
}
#endif

#elif defined VERTEX_SHADER
uniform mat4 u_view;        // eye from world
uniform mat4 u_projection;  // clip from eye
in vec3 in_position;        // world, metres
in vec3 in_normal;          // world, unit
in vec3 in_color_a;         // linear RGB of the checker's even cells
in vec3 in_color_b;         // linear RGB of the odd cells
in float in_cell;           // checker cell size, metres
// Everything but the checker's filter is constant over a face or affine in the world position,
// so it is computed here, per vertex, and the fragment shader only filters the checker.
out vec2 v_checker;         // checker coordinates in the face's own plane, cells
flat out vec3 v_color_a;    // lit colours of the even and odd cells
flat out vec3 v_color_b;
out float v_eye_depth;
void main() {
    vec4 eye = u_view * vec4(in_position, 1.0);
    vec3 n = normalize(in_normal);
    vec2 p = abs(n.x) > 0.5 ? in_position.zy : (abs(n.y) > 0.5 ? in_position.xz : in_position.xy);
    v_checker = p / in_cell + 0.25;  // offset so cell edges do not line up with the eye's axes
    const vec3 light = normalize(vec3(0.3, 0.8, 0.5));
    float shade = 0.6 + 0.4 * abs(dot(n, light));
    v_color_a = in_color_a * shade;
    v_color_b = in_color_b * shade;
    v_eye_depth = -eye.z;
    gl_Position = u_projection * eye;
}

#elif defined FRAGMENT_SHADER
in vec2 v_checker;
flat in vec3 v_color_a;
flat in vec3 v_color_b;
in float v_eye_depth;
out vec4 f_out;

// Antiderivative of the unit square wave (+1 on [0,1), -1 on [1,2)): a triangle wave.
float square_integral(float x) {
    return 1.0 - abs(1.0 - mod(x, 2.0));
}

// The square wave box-filtered over width w (cells): exact average over the pixel footprint.
float filtered_square(float x, float w) {
    w = max(w, 1e-4);
    return (square_integral(x + 0.5 * w) - square_integral(x - 0.5 * w)) / w;
}

void main() {
#if DEPTH_PASS
    f_out = vec4(v_eye_depth, 0.0, 0.0, 1.0);
#else
    vec2 p = v_checker;
    vec2 w = fwidth(p);
    // A separable box filter of a separable product is the product of the 1-D filters.
    float c = filtered_square(p.x, w.x) * filtered_square(p.y, w.y);
    f_out = vec4(mix(v_color_b, v_color_a, 0.5 + 0.5 * c), 1.0);
#endif
}
#endif
