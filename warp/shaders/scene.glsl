// The test scene (warp/scene.py): boxes with a box-filtered checker, lit by a fixed light.
// Nothing depends on the eye position except the projection, so every view is ground truth
// for every other. Compiled twice: DEPTH_PASS=0 writes linear-light colour (into an sRGB
// multisample target), DEPTH_PASS=1 writes linear depth in metres along -Z (into R32F).
#version 330 core

#if defined VERTEX_SHADER
uniform mat4 u_view;        // eye from world
uniform mat4 u_projection;  // clip from eye
in vec3 in_position;        // world, metres
in vec3 in_normal;          // world, unit
in vec3 in_color_a;         // linear RGB of the checker's even cells
in vec3 in_color_b;         // linear RGB of the odd cells
in float in_cell;           // checker cell size, metres
out vec3 v_world;
out vec3 v_normal;
out vec3 v_color_a;
out vec3 v_color_b;
out float v_cell;
out float v_eye_depth;
void main() {
    vec4 eye = u_view * vec4(in_position, 1.0);
    v_world = in_position;
    v_normal = in_normal;
    v_color_a = in_color_a;
    v_color_b = in_color_b;
    v_cell = in_cell;
    v_eye_depth = -eye.z;
    gl_Position = u_projection * eye;
}

#elif defined FRAGMENT_SHADER
in vec3 v_world;
in vec3 v_normal;
in vec3 v_color_a;
in vec3 v_color_b;
in float v_cell;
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
    vec3 n = normalize(v_normal);
    // Checker coordinates in the face's own plane.
    vec2 p = abs(n.x) > 0.5 ? v_world.zy : (abs(n.y) > 0.5 ? v_world.xz : v_world.xy);
    p = p / v_cell + 0.25;  // offset so cell edges do not line up with the eye's axes
    vec2 w = fwidth(p);
    // A separable box filter of a separable product is the product of the 1-D filters.
    float c = filtered_square(p.x, w.x) * filtered_square(p.y, w.y);
    vec3 base = mix(v_color_b, v_color_a, 0.5 + 0.5 * c);
    const vec3 light = normalize(vec3(0.3, 0.8, 0.5));
    float shade = 0.6 + 0.4 * abs(dot(n, light));
    f_out = vec4(base * shade, 1.0);
#endif
}
#endif
