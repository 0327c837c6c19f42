#version 330 core
// mcloc block shader: unlit; face shading and biome tint are baked into vertex colours by the mesher.
layout(location = 0) in vec3 position;   // world coordinates
layout(location = 1) in vec2 tile;       // atlas coordinates of the face's tile origin
layout(location = 2) in vec2 local;      // coordinates on the face in tiles (0..L along a merged run)
layout(location = 3) in vec4 color;

uniform mat4 view_proj;

out vec2 v_tile;
out vec2 v_local;
out vec4 tint;

void main()
{
    gl_Position = view_proj * vec4(position, 1.0);
    v_tile = tile;
    v_local = local;
    tint = color;
}
