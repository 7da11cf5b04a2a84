// Rodrigues' rotation: v rotated by angle a (radians, right-handed) about the unit axis k.
vec3 rotate(vec3 v, vec3 k, float a) {
    return v * cos(a) + cross(k, v) * sin(a) + k * dot(k, v) * (1.0 - cos(a));
}
