#version 330 core
// mcloc block shader: unlit; face shading and biome tint are baked into vertex colours by the mesher.
layout(location = 0) in vec3 position;   // world coordinates
layout(location = 1) in vec2 texcoord;   // atlas coordinates
layout(location = 2) in vec4 color;

uniform mat4 view_proj;

out vec2 uv;
out vec4 tint;

void main()
{
    gl_Position = view_proj * vec4(position, 1.0);
    uv = texcoord;
    tint = color;
}
