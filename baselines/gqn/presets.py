"""Size presets of the four GQN localizers (network sizes, not datasets: those are :mod:`walker.presets`;
``mcloc-train --preset`` and the plugins' ``preset`` config name one of these). ``paper`` is appendix B
exactly; ``small`` keeps its architecture with fewer channels, kernel 3 and fewer recurrent layers
(docs/models.md gives both side by side); ``tiny`` is for tests; ``small_match`` and ``tiny_match`` add
disc_att's matching recipe. One source of truth: every network reads its sizes from a :class:`Sizes`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any


@dataclass(frozen=True)
class Sizes:
    width: int = 32          # w: representation/key CNNs (w, w, 2w, w, w, 2w), query CNN (w, 2w, 2w, 2w, 2w)
    hidden: int = 128        # DRAW recurrent state and canvas channels (8 x 8 x hidden)
    layers: int = 8          # DRAW recurrent layers
    lstm_kernel: int = 5     # DRAW conv-LSTM kernel (GQN's 5 x 5; the appendix does not restate it)
    z_channels: int = 3      # latent channels per DRAW layer at 8 x 8 (GQN's choice; not in the appendix)
    loc_kernel: int = 5      # the localization network's last conv [k=5, s=1, c=4]
    mlp_hidden: int = 256    # hidden units of the per-map 3-layer MLPs (not in the appendix)
    att_layers: int = 10     # disc_att: recurrent attention layers between layers 5 and 6
    att_mlp: int = 64        # disc_att: the 3-layer MLP on each attention read
    att_match: int = 0       # disc_att: 0 the appendix's reader; 1 the matching reader (docs/models.md, "matching");
                             # 2 the same, every layer's queries from the target's encoding instead of the state
    att_mixture: int = 0     # disc_att: 1 mixes each map with the attention-weighted kernels of the context poses
    gen_match: int = 0       # gen_att: R > 0 the generator's matching reader (per-location reads scored by a pose
                             # kernel, the patch's location and a centred cosine; docs/models.md, "matching"),
                             # its values projected to R channels
    gen_panorama: int = 0    # gen: B > 0 conditions the generator also on the representation seen toward the query's
                             # yaw: per-image representations summed in B yaw bins, mixed by a kernel on the yaw
    gen_variance: int = 0    # gen, gen_att: 1 the decoder predicts each pixel's standard deviation (above
                             # nets.draw.STD_FLOOR) instead of the fixed sigma (docs/models.md, "learned variance")
    rep_panorama: int = 0    # disc: B > 0 adds the panorama, a summed representation in B yaw bins that the target
                             # is matched against, its match weighing kernel maps around the bins' poses

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    def for_model(self, model: str) -> Sizes:
        """These sizes as ``model`` reads them: the recipe keys only another model reads at their defaults (so a
        disc checkpoint's sizes compare equal whatever ``gen_match`` a preset gives gen_att)."""
        return replace(self, **{k: getattr(Sizes, k) for k, m in ONLY_FOR.items() if model not in m})

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Sizes:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown size key(s) {unknown}; valid: {sorted(known)}")
        return cls(**{k: int(v) for k, v in d.items()})


MODELS = ("gen", "gen_att", "disc", "disc_att")
# the recipes' keys and the models that read them
ONLY_FOR = {"att_match": ("disc_att",), "att_mixture": ("disc_att",), "rep_panorama": ("disc",),
            "gen_match": ("gen_att",), "gen_panorama": ("gen",), "gen_variance": ("gen", "gen_att")}
GENERATIVE = ("gen", "gen_att")

PRESETS: dict[str, Sizes] = {
    "paper": Sizes(),
    "small": Sizes(width=16, hidden=64, layers=4, lstm_kernel=3, z_channels=3, loc_kernel=3, mlp_hidden=128,
                   att_layers=4, att_mlp=32),
    "tiny": Sizes(width=4, hidden=8, layers=2, lstm_kernel=3, z_channels=2, loc_kernel=3, mlp_hidden=16,
                  att_layers=2, att_mlp=8),
}
# ``small`` with the matching recipes (docs/models.md, "matching"): disc_att's reader and mixture maps, disc's
# panorama, gen_att's matching reader, gen's yaw bins; the preset the bundled disc and disc_att are trained at,
# and the next gen and gen_att
PRESETS["small_match"] = replace(PRESETS["small"], att_match=1, att_mixture=1, rep_panorama=72, gen_match=32,
                                 gen_panorama=36)
# small and small_match with the generative models' learned per-pixel variance (docs/models.md, "learned
# variance"): the presets of the bundled gen and gen_att with that one key changed
PRESETS["small_var"] = replace(PRESETS["small"], gen_variance=1)
PRESETS["small_match_var"] = replace(PRESETS["small_match"], gen_variance=1)
# tests: tiny with the recipes at w = 16, the narrowest at which the copy-task test learns to match (at w = 8 the
# source image keeps chance attention over 150 iterations; tests/baselines/test_copy_task.py)
PRESETS["tiny_match"] = replace(PRESETS["tiny"], width=16, att_match=1, att_mixture=1, rep_panorama=36, gen_match=32,
                                gen_panorama=36)


PRESETS["tiny_var"] = replace(PRESETS["tiny"], gen_variance=1)   # tests: the learned variance


# the preset each model's plugin uses by default: the one its bundled checkpoint was trained at
SHIPPED = {"gen": "small", "gen_att": "small_match", "disc": "small_match", "disc_att": "small_match"}


def preset(name: str) -> Sizes:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
