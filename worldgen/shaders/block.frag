#version 330 core
// Texture x baked vertex colour. A merged quad repeats its tile: the atlas is sampled at
// tile origin + fract(local) * tile size, with the gradients of the unwrapped coordinate so the mip level
// does not jump at the repeats. Cut-out texels (plants) are discarded so they neither colour nor occlude
// what lies behind them.
uniform sampler2D atlas;
uniform vec2 tile_size;

in vec2 v_tile;
in vec2 v_local;
in vec4 tint;
out vec4 frag_color;

void main()
{
    vec2 uv = v_tile + fract(v_local) * tile_size;
    vec4 t = textureGrad(atlas, uv, dFdx(v_local) * tile_size, dFdy(v_local) * tile_size);
    if (t.a < 0.5) {
        discard;
    }
    frag_color = clamp(tint * t, 0.0, 1.0);
}
