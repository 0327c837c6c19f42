#version 330 core
// Texture x baked vertex colour; cut-out texels (plants) are discarded so they neither colour nor
// occlude what lies behind them.
uniform sampler2D atlas;

in vec2 uv;
in vec4 tint;
out vec4 frag_color;

void main()
{
    vec4 t = texture(atlas, uv);
    if (t.a < 0.5) {
        discard;
    }
    frag_color = clamp(tint * t, 0.0, 1.0);
}
