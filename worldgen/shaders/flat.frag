#version 330 core
// mcloc block shader: texture x baked vertex colour; cut-out texels (plants) are discarded so they
// neither colour nor occlude what lies behind them.
struct Material {
    vec4 base_color_factor;
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};
uniform Material material;

in vec2 uv;
in vec4 tint;
out vec4 frag_color;

void main()
{
    vec4 c = material.base_color_factor * tint;
#ifdef HAS_BASE_COLOR_TEX
    vec4 t = texture(material.base_color_texture, uv);
    if (t.a < 0.5) {
        discard;
    }
    c *= t;
#endif
    frag_color = clamp(c, 0.0, 1.0);
}
