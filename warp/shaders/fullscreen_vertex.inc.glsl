// A whole vertex stage for fragment-only passes: the covering triangle, no outputs; the
// fragment stage works from gl_FragCoord.
#include "fullscreen_triangle.inc.glsl"
void main() {
    gl_Position = vec4(fullscreen_triangle_ndc(), 0.0, 1.0);
}
