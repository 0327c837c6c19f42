"""The GQN networks against appendix B: a shape walk of each model at the paper preset, and the properties of
patch attention that a public implementation gets wrong (scenes mixed in a batch, patches given the wrong
image's pose, a different query in training and in sampling)."""

from __future__ import annotations

import pytest
import torch

from baselines.gqn.models import build
from baselines.gqn.nets.layers import ConvStack
from baselines.gqn.presets import PRESETS

PAPER = PRESETS["paper"]
TINY = PRESETS["tiny"]


def _convs(stack: ConvStack) -> list[tuple[int, int, int]]:
    return [(m.kernel_size[0], m.stride[0], m.out_channels) for m in stack if isinstance(m, torch.nn.Conv2d)]


def _shapes(module: torch.nn.Module, run) -> list[tuple[int, ...]]:
    seen: list[tuple[int, ...]] = []
    hooks = [m.register_forward_hook(lambda _m, _i, o: seen.append(tuple(o.shape[1:])))
             for m in module if isinstance(m, torch.nn.Conv2d)]
    run()
    for h in hooks:
        h.remove()
    return seen


def _episode(b: int = 1, k: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, k, 3, 32, 32, generator=g), torch.randn(b, k, 7, generator=g),
            torch.rand(b, 3, 32, 32, generator=g), torch.randn(b, 7, generator=g))


def test_representation_walks_the_appendix_layers() -> None:
    net = build("gen", PAPER)
    rep = net.context.net
    assert _convs(rep.pre) == [(2, 2, 32), (3, 1, 32), (2, 2, 64)]
    assert _convs(rep.post) == [(3, 1, 32), (3, 1, 32), (3, 1, 64)]
    assert rep.post[0].in_channels == 64 + 7  # the pose 7-vector concatenated after layer 3
    ci, cp, _, _ = _episode()
    shapes = _shapes(rep.pre, lambda: rep(ci, cp)[0]) + _shapes(rep.post, lambda: rep(ci, cp)[0])[:3]
    assert shapes[:3] == [(32, 16, 16), (32, 16, 16), (64, 8, 8)]
    with torch.no_grad():
        assert tuple(rep(ci, cp)[0].shape) == (1, 64, 8, 8)  # summed over the context into 8 x 8 x 64


def test_draw_has_eight_layers_of_128_channel_state_and_canvas() -> None:
    net = build("gen", PAPER)
    d = net.draw
    assert len(d.layers) == 8 and len({id(x) for x in d.layers}) == 8  # weights not shared
    layer = d.layers[0]
    assert layer.gen.out_channels == 4 * 128 and layer.canvas.out_channels == 128
    ci, cp, t, tp = _episode()
    with torch.no_grad():
        mean, kl, zs, std = d.run(net.prepare(ci, cp, t), tp, 1, target=t)
    assert tuple(mean.shape) == (1, 3, 32, 32) and tuple(kl.shape) == (1, 8) and len(zs) == 8 and std is None
    assert tuple(zs[0].shape) == (1, PAPER.z_channels, 8, 8)


def test_patch_dictionary_and_key_cnn_follow_the_appendix() -> None:
    net = build("gen_att", PAPER)
    pd = net.context.net
    assert _convs(pd.key_net) == [(2, 2, 32), (3, 1, 32), (2, 2, 64), (1, 1, 32), (1, 1, 32), (1, 1, 64)]
    ci, cp, _, _ = _episode(k=3)
    with torch.no_grad():
        d = pd(ci, cp)
    # 8 x 8 keys per image, one 8 x 8 x 3 patch per key (stride 4: overlap 4), value = patch, pose, xy, key
    assert tuple(d.keys.shape) == (1, 3 * 64, 64)
    assert tuple(d.values.shape) == (1, 3 * 64, 192 + 7 + 2 + 64)
    # the patch of key (row 1, col 2) of image 0 is the 8 x 8 window at (4 - 2, 8 - 2) of the padded image
    img = torch.nn.functional.pad(ci[0, 0], (2, 2, 2, 2))
    want = img[:, 4:12, 8:16].reshape(-1)
    assert torch.equal(d.values[0, 1 * 8 + 2, :192], want)
    assert torch.equal(d.values[0, 64 + 5, 192:199], cp[0, 1])  # an image-1 patch carries image 1's pose


def test_localization_network_walks_the_appendix_layers() -> None:
    net = build("disc", PAPER)
    loc = net.loc
    assert _convs(loc.query) == [(3, 2, 32), (3, 2, 64), (3, 1, 64), (1, 1, 64), (1, 1, 64)]
    assert _convs(loc.second) == [(3, 1, 64), (3, 1, 64), (3, 1, 64), (5, 1, 4)]
    assert loc.second[0].in_channels == 128  # query features concatenated with the representation
    for head in loc.heads.values():
        assert sum(isinstance(m, torch.nn.Linear) for m in head) == 3
    ci, cp, t, _ = _episode()
    with torch.no_grad():
        maps = net(ci, cp, t)
    assert {k: tuple(v.shape) for k, v in maps.items()} == {"xy": (1, 100, 100), "z": (1, 100), "yaw": (1, 360),
                                                          "pitch": (1, 50)}
    for v in maps.values():
        assert torch.allclose(v.flatten(1).exp().sum(1), torch.ones(1), atol=1e-5)
    att = build("disc_att", PAPER).loc
    assert len(att.attention) == 10 and att.second[0].in_channels == 64
    assert sum(isinstance(m, torch.nn.Linear) for m in att.attention[0].mlp) == 3
    assert att.attention[0].mlp[0].out_features == 64


MATCH = PRESETS["tiny_match"]  # every model's matching recipe (docs/models.md, section 6)
MODELS = ["gen_att", "disc_att", "gen", "disc", "gen_att+match", "disc_att+match", "disc+match", "gen+match"]


def _f64(model: str):
    """A seeded tiny model in float64 (``+match``: with its matching recipe): untrained nets respond only weakly
    to the context, so invariances are checked to 1e-9 and sensitivities against that floor."""
    torch.manual_seed(0)
    base, _, match = model.partition("+")
    net = build(base, MATCH if match else TINY).double().eval()
    if base.endswith("_att"):
        # Sharpen the untrained attention: with near-uniform weights a read averages every patch, and an
        # average of poses cannot tell which image each pose belongs to.
        with torch.no_grad():
            net.context.net.key_net[-1].weight.mul_(30.0)
    return net


def _ep64(b: int, k: int):
    ci, cp, t, tp = (x.double() for x in _episode(b=b, k=k))
    return ci, cp * 10, t, tp  # large pose inputs, so that an untrained net's response to them stands out


def _gen_out(net, ci, cp, t, tp):
    with torch.no_grad():
        ll, kl = net.elbo_terms(net.prepare(ci, cp, t), tp, t, 0.3)
        return ll - kl.sum(1)


def _disc_out(net, ci, cp, t, tp):
    with torch.no_grad():
        return net(ci, cp, t)["xy"].flatten(1)


@pytest.mark.parametrize("model", MODELS)
def test_a_scene_never_sees_another_scenes_context(model: str) -> None:
    net = _f64(model)
    out = _gen_out if model.startswith("gen") else _disc_out
    ci, cp, t, tp = _ep64(2, 4)
    a = out(net, ci, cp, t, tp)
    ci2, cp2 = ci.clone(), cp.clone()
    ci2[1] = torch.rand_like(ci2[1])
    cp2[1] = torch.randn_like(cp2[1])
    b = out(net, ci2, cp2, t, tp)
    assert (a[0] - b[0]).abs().max() < 1e-9, "scene 0 changed when scene 1's context did"
    assert (a[1] - b[1]).abs().max() > 1e-7


@pytest.mark.parametrize("model", MODELS)
def test_context_is_a_set_of_image_pose_pairs(model: str) -> None:
    net = _f64(model)
    out = _gen_out if model.startswith("gen") else _disc_out
    ci, cp, t, tp = _ep64(1, 5)
    a = out(net, ci, cp, t, tp)
    perm = torch.tensor([3, 0, 4, 1, 2])
    assert (a - out(net, ci[:, perm], cp[:, perm], t, tp)).abs().max() < 1e-12
    assert (a - out(net, ci, cp[:, perm], t, tp)).abs().max() > 1e-9, \
        "permuting only the poses left the output unchanged: patches do not carry their own image's pose"


def test_elbo_and_sampling_paths_query_the_dictionary_alike() -> None:
    """Given the same latents, the sampling path follows the ELBO path's states, and its attention weights
    are the same: the query comes from the generator's state in both."""
    net = _f64("gen_att")
    ci, cp, t, tp = _ep64(2, 3)
    net.draw.record = []
    with torch.no_grad():
        mean_e, _, zs, _ = net.draw.run(net.prepare(ci, cp, t), tp, 1, target=t)
    w_elbo, net.draw.record = net.draw.record, []
    with torch.no_grad():
        mean_s = net.sample(ci, cp, tp, z_given=zs)
    w_sample, net.draw.record = net.draw.record, None
    assert len(w_elbo) == len(w_sample) == TINY.layers
    for we, ws in zip(w_elbo, w_sample, strict=True):
        assert torch.allclose(we, ws, atol=1e-12)
    assert torch.allclose(mean_e, mean_s, atol=1e-12)
    assert not torch.allclose(w_elbo[0], w_elbo[-1])  # the query does move with the state


@pytest.mark.slow
def test_compiled_scoring_matches_eager() -> None:
    """The ``compile`` option pads calls to a few shapes; its scores equal the eager ones (checker tolerance)."""
    import numpy as np

    from baselines.learned import Gen
    from benchmark.checker import ATOL, RTOL, synthetic_batch

    batch, truth = synthetic_batch(2, 3)
    rng = np.random.default_rng(0)
    poses = np.stack([rng.uniform(-1, 1, (2, 5)), rng.uniform(-1, 1, (2, 5)), np.zeros((2, 5)),
                      rng.uniform(-180, 180, (2, 5)), np.zeros((2, 5))], -1)
    eager = Gen(config={"preset": "tiny", "precision": "fp32", "rows": 4})
    comp = Gen(config={"preset": "tiny", "precision": "fp32", "rows": 8, "compile": True})
    # rows 8, batch 2: 11 candidates per episode go as 8 (one episode per call) and 3 (both episodes, 4
    # candidates each, the last repeated); 3 as 2 episodes x 4 too; 1 as 2 x 1. A batch of 3 with 3 candidates
    # goes as 2 x 4 and then the last episode twice (repeated to fill the call). Three shapes, each compiled once.
    three, _ = synthetic_batch(3, 3)
    for bt, cands in ((batch, np.concatenate([poses, poses[:, ::-1], poses[:, :1]], 1)), (batch, poses[:, :3]),
                      (batch, poses[:, 1:2]), (three, np.concatenate([poses, poses[:1]])[:, :3])):
        a = eager.log_likelihood(eager.encode(bt), bt, cands)
        b = comp.log_likelihood(comp.encode(bt), bt, cands)
        assert b.shape == cands.shape[:2] and np.allclose(b, a, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("model", ["gen", "gen_att", "gen_att+match", "gen+match"])
def test_the_first_layers_zero_state_shortcut_changes_nothing(model: str) -> None:
    """run() takes the first layer's convolutions of the all-zero initial states as their biases: the ELBO,
    the prior samples and every trainable weight's gradient are those of the full convolutions."""
    net = _f64(model)
    ci, cp, t, tp = _ep64(2, 3)
    noise = [torch.randn(2, TINY.z_channels, 8, 8, dtype=torch.float64) for _ in range(TINY.layers)]
    got = []
    for zero_start in (True, False):
        net.draw.zero_start = zero_start
        net.zero_grad()
        ll, kl = net(ci, cp, t, tp, 0.3, noise=noise)
        (ll - kl.sum(1)).sum().backward()
        with torch.no_grad():
            elbo = _gen_out(net, ci, cp, t, tp)
            sample = net.sample(ci, cp, tp, generator=torch.Generator().manual_seed(1))
        got.append((elbo, sample, {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}))
    (e1, s1, g1), (e2, s2, g2) = got
    assert torch.allclose(e1, e2, rtol=0, atol=1e-10) and torch.allclose(s1, s2, rtol=0, atol=1e-12)
    assert g1.keys() == g2.keys() and len(g1) > 10
    for n in g1:
        assert torch.allclose(g1[n], g2[n], rtol=1e-9, atol=1e-12), n
    first = net.draw.layers[0]
    assert not first.inf.weight.requires_grad and not first.prior.weight.requires_grad


def test_gen_match_weights_are_the_softmax_of_the_three_documented_terms() -> None:
    """The matching reader computes its logits as one product of stacked rows; they must equal the documented sum
    (scale0 * pose kernel + scale1 * location Gaussian + scale2 * centred cosine) up to a constant per row, i.e.
    give the same softmax. Each term's scale is set apart so that a dropped or mis-scaled term shows."""
    from baselines.gqn.nets.attention import LOCATION_WIDTH, GenMatchReader, PatchDictionary
    from baselines.gqn.nets.layers import location_coords

    torch.manual_seed(0)
    sizes = MATCH
    d_net = PatchDictionary(sizes).double()
    b, k, m = 2, 3, 4
    d = d_net(torch.rand(b, k, 3, 32, 32, dtype=torch.float64), torch.randn(b, k, 7, dtype=torch.float64))
    reader = GenMatchReader(sizes.hidden, d_net.key_dim, d_net.value_dim, sizes.gen_match).double()
    with torch.no_grad():
        reader.log_scale.copy_(torch.tensor([2.0, 0.7, 3.0], dtype=torch.float64).log())
    state = torch.randn(b * m, sizes.hidden, 8, 8, dtype=torch.float64)
    query7 = torch.randn(b * m, 7, dtype=torch.float64)
    w = reader.weights(state, d, m, query7).unflatten(1, (m, 64))                    # (B, M, 64, N)

    s = reader.log_scale.exp().float()  # the reader rounds its scales to fp32 (0-d: the products stay fp64)
    q = reader.project(reader.query(state).flatten(2).transpose(1, 2)).unflatten(0, (b, m))  # (B, M, 64, Dk)
    keys = reader.project(d.keys)
    mean = keys.mean(1, keepdim=True)
    cos = torch.einsum("bmld,bnd->bmln", torch.nn.functional.normalize(q - mean[:, None], dim=-1),
                       torch.nn.functional.normalize(keys - mean, dim=-1))
    f = reader.pose.features
    pose = torch.einsum("bmf,bkf->bmk", f(query7).unflatten(0, (b, m)), f(d.poses7)).repeat_interleave(64, 2)
    loc = location_coords(8, 8, torch.float64, torch.device("cpu"))
    near = (-((loc[:, None] - loc[None]) ** 2).sum(-1) / (2 * LOCATION_WIDTH ** 2)).repeat(1, k)  # (64, N)
    ref = torch.softmax(s[0] * pose[:, :, None] + s[1] * near + s[2] * cos, -1)
    assert torch.allclose(w, ref, atol=1e-12, rtol=0)
    assert w.sum(-1).sub(1).abs().max() < 1e-12


def test_gen_match_reads_in_row_blocks_as_in_one_product() -> None:
    """Without recorded weights the matching reader takes its query rows READ_ROWS at a time (fast: the logits
    stay in cache); each row's softmax and read are its own, so the reads equal those of the one big product."""
    from baselines.gqn.nets.attention import READ_ROWS, GenMatchReader, PatchDictionary

    torch.manual_seed(0)
    sizes = MATCH
    d_net = PatchDictionary(sizes)
    b, k, m = 2, 3, 2 * READ_ROWS // 64 + 1   # three blocks, the last one partial
    d = d_net(torch.rand(b, k, 3, 32, 32), torch.randn(b, k, 7))
    reader = GenMatchReader(sizes.hidden, d_net.key_dim, d_net.value_dim, sizes.gen_match)
    state, query7 = torch.randn(b * m, sizes.hidden, 8, 8), torch.randn(b * m, 7)
    with torch.no_grad():
        blocks, none = reader(state, d, m, query7)
        whole, w = reader(state, d, m, query7, keep_weights=True)
    assert none is None and w.shape == (b, m * 64, k * 64)
    assert torch.allclose(blocks, whole, atol=1e-6, rtol=0)
