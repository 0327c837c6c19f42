"""Grids, episodes and metrics pinned down by an oracle and by the analytic scores of a flat map."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from benchmark.belief import BeliefError, PoseBelief
from benchmark.episodes import EpisodeSource, episode_specs
from benchmark.grids import PITCH, YAW, X, Y, wrap_degrees
from benchmark.harness import BenchConfig, run
from benchmark.results import partial_line
from mcloc.precision import cpu_model

HERE = Path(__file__).parent
PLUGINS = HERE / "plugins_for_tests.py"


def test_grids_match_the_paper() -> None:
    assert X.n == Y.n == 100 and X.width == pytest.approx(0.02)
    assert YAW.n == 360 and PITCH.n == 50 and PITCH.lo == -20 and PITCH.hi == 30
    assert X.index(-1.0) == 0 and X.index(0.999) == 99 and X.index(1.7) == 99 and X.index(-3) == 0
    assert YAW.index(-180.0) == 0 and YAW.index(179.9) == 359 and YAW.index(180.0) == 0 and YAW.index(-181) == 359
    assert wrap_degrees(350.0) == -10.0 and wrap_degrees(-190.0) == 170.0


def test_episodes_are_derivable_and_identical_for_every_run() -> None:
    a = episode_specs(7, 100, (5, 10, 20), seed=0)
    b = episode_specs(7, 100, (5, 10, 20), seed=0)
    assert a == b and len(a) == 21
    for s in a:
        assert len(set(s.context) | {s.target}) == s.k + 1
    assert episode_specs(7, 100, (5,), seed=1) != episode_specs(7, 100, (5,), seed=0)
    assert episode_specs(7, 100, (5,), episodes=3) == a[:3]


def test_belief_validation_names_the_problem() -> None:
    b = PoseBelief.uniform(2)
    b.validate(2)
    with pytest.raises(BeliefError, match="xy map has shape"):
        PoseBelief(xy=np.zeros((2, 5, 5))).validate(2)
    bad = PoseBelief.uniform(2)
    bad.yaw = bad.yaw + 0.5
    with pytest.raises(BeliefError, match="yaw map is not normalized") as e:
        bad.validate(2)
    assert e.value.episode == 0
    with pytest.raises(BeliefError, match="no maps"):
        PoseBelief().validate(2)


def test_oracle_scores_zero_error_and_the_best_log_probabilities(bench_data: Path, tmp_path: Path) -> None:
    res = json.loads(run(BenchConfig(f"{PLUGINS}:Oracle", bench_data, out=tmp_path, config={"data": str(bench_data)},
                                     figures=0)).read_text())
    for k, agg in res["per_context"].items():
        assert agg["xy_mse"]["value"] == 0.0 and agg["yaw_mse_rad2"]["value"] == 0.0, k
        assert agg["xy_mse"]["ci95"] == [0.0, 0.0]
        assert agg["xy_logp"]["value"] > -1e-5 and agg["yaw_logp"]["value"] > -1e-5
        assert agg["z_mae_blocks"]["value"] == 0.0 and agg["pitch_mae_deg"]["value"] == 0.0
        assert agg["recall_pos_1b"]["value"] == 1.0 and agg["recall_yaw_5deg"]["value"] == 1.0


def test_uniform_scores_the_analytic_log_probabilities(bench_data: Path, tmp_path: Path) -> None:
    res = json.loads(run(BenchConfig("uniform", bench_data, out=tmp_path, figures=0)).read_text())
    src = EpisodeSource(bench_data)
    for k, agg in res["per_context"].items():
        assert agg["xy_logp"]["value"] == pytest.approx(-np.log(10000), abs=1e-9)
        assert agg["yaw_logp"]["value"] == pytest.approx(-np.log(360), abs=1e-9)
        assert agg["pitch_logp"]["value"] == pytest.approx(-np.log(50), abs=1e-9)
        # The context-mass test: the union of 3x3 cells around the context poses, counted independently.
        want = []
        for spec in src.specs((int(k),)):
            ctx = src.poses([spec])[0, :-1]  # the episode frame, as the plugin saw them
            cells = set()
            for x, y in ctx[:, :2]:
                i, j = int(np.clip(np.floor((x + 1) / 0.02), 0, 99)), int(np.clip(np.floor((y + 1) / 0.02), 0, 99))
                cells |= {(a, b) for a in range(i - 1, i + 2) for b in range(j - 1, j + 2) if 0 <= a < 100 and 0 <= b < 100}
            want.append(np.log(len(cells) / 10000))
        assert agg["xy_ctx_logmass"]["value"] == pytest.approx(np.mean(want), abs=1e-9)
    # A flat map's estimate is the tied cell nearest the grid's centre (lowest index among the four there);
    # for yaw nearest 0 degrees (the tied cells' circular mean is undefined).
    for ep in res["episodes"]:
        assert ep["xy_est"] == [X.centres[49], Y.centres[49]] and ep["yaw_est"] == -0.5
        assert ep["z_est"] == pytest.approx(-0.01) and ep["pitch_est"] == 4.5


def test_ties_go_to_the_cell_nearest_the_centre_wherever_the_tied_cells_lie() -> None:
    from benchmark.metrics import estimate_cells

    xy = np.full((4, 100, 100), -np.inf)
    xy[0, 3, 97] = 0.0                                  # one maximum, far from the centre: it is the estimate
    xy[1, [49, 50, 60], [50, 49, 60]] = 0.0             # ties near the centre: the lower index of the two nearest
    xy[2, [0, 2, 99], [0, 99, 1]] = 0.0                 # ties all far out: (2, 99) and (99, 1) are nearer than (0, 0)
    xy[3] = 0.0                                         # flat
    assert estimate_cells(xy, "xy").tolist() == [[3, 97], [49, 50], [2, 99], [49, 49]]
    yaw = np.full((3, 360), -np.inf)
    yaw[0, [10, 20, 30]] = 0.0                          # circular mean 20 degrees after the grid's start: cell 20
    yaw[1, [0, 358]] = 0.0                              # across the wrap: both 1 degree from their mean, 179.5
    yaw[2] = 0.0                                        # flat: nearest 0 degrees, cell 179 (-0.5) before 180
    assert estimate_cells(yaw, "yaw").tolist() == [20, 0, 179]


def test_generative_grid_search_finds_the_truth_full_and_coarse(bench_data: Path, tmp_path: Path) -> None:
    for mode in ("full", "coarse"):
        res = json.loads(run(BenchConfig(f"{PLUGINS}:OracleGenerative", bench_data, out=tmp_path / mode,
                                         config={"data": str(bench_data)}, figures=0, search=mode)).read_text())
        assert res["components"] == {"xy": True, "z": False, "yaw": True, "pitch": False}
        for agg in res["per_context"].values():
            assert agg["xy_mse"]["value"] == 0.0 and agg["yaw_mse_rad2"]["value"] == 0.0
            assert "z_mae_blocks" not in agg and "pitch_mae_deg" not in agg  # absent, not scored
        per_ep = 10000 + 360 if mode == "full" else 625 + 16 * 16 + 36 + 40
        assert res["timing"]["candidates"] == per_ep * len(res["episodes"])
        # its times name the machine they were measured on
        assert res["timing"]["cpu"] == cpu_model() and res["timing"]["cores"] == os.cpu_count()


def test_a_refined_run_scores_only_what_each_episode_asks_for(bench_data: Path, tmp_path: Path) -> None:
    # each episode's refined search asks for its own candidates; a run on the CPU must not pad one episode's
    # calls to another's (the padding costs a plugin what real candidates do)
    from benchmark.search import SearchStats, conditioning_of, search_scores
    from tests.benchmark.plugins_for_tests import OracleGenerative

    cfg = {"data": str(bench_data)}
    res = json.loads(run(BenchConfig(f"{PLUGINS}:OracleGenerative", bench_data, out=tmp_path, config=cfg, figures=0)).read_text())
    src, loc, alone = EpisodeSource(bench_data), OracleGenerative(config=cfg), SearchStats()
    for s in src.specs():
        search_scores(loc, src.batch([s]), conditioning_of(src.poses([s])[:, -1]), "refined", stats=alone)
    assert res["header"]["search"] == "refined" and res["timing"]["candidates"] == alone.candidates


def test_block_sums_are_the_box_average() -> None:
    import torch
    import torch.nn.functional as F

    from mcloc.downscale import block_sums, to_float

    img = np.random.default_rng(0).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    ours = to_float(block_sums(img, 32), 4)
    assert ours.shape == (2, 3, 32, 32)
    pooled = F.avg_pool2d(torch.from_numpy(img).permute(0, 3, 1, 2).float() / 255.0, 4).numpy()
    assert np.allclose(ours, pooled, atol=1e-6)
    assert ours[0, 1, 0, 0] == pytest.approx(img[0, :4, :4, 1].mean() / 255.0, abs=1e-7)


def test_the_frame_cache_changes_nothing(bench_data: Path, tmp_path: Path) -> None:
    a = EpisodeSource(bench_data, use_cache=True)
    b = EpisodeSource(bench_data, use_cache=False)
    specs = a.specs((5, 20))
    for k in (5, 20):
        ks = [s for s in specs if s.k == k]
        ba, bb = a.batch(ks), b.batch(ks)
        assert np.array_equal(ba.context_images, bb.context_images) and np.array_equal(ba.target_images, bb.target_images)
        assert np.array_equal(a.poses(ks), b.poses(ks)) and ba.context_images.shape == (len(ks), k, 3, 32, 32)
    sc = a.data.scene("test", 0, frames=[3])  # the tiny dataset is 32 px already: the cache is the identity
    assert np.allclose(a._images(np.array([0]), np.array([[3]]))[1][0], sc.images[0].transpose(2, 0, 1) / 255.0, atol=1e-7)
    r1 = json.loads(run(BenchConfig("nearest_image", bench_data, out=tmp_path / "c", figures=0)).read_text())
    r2 = json.loads(run(BenchConfig("nearest_image", bench_data, out=tmp_path / "n", figures=0, use_cache=False)).read_text())
    assert r1["per_context"] == r2["per_context"]


def _reference_scores(belief: PoseBelief, truth: np.ndarray, ctx: np.ndarray) -> list[dict[str, float]]:
    """The metrics computed one episode at a time, the plain way: an independent check of score_batch."""
    out = []
    for b in range(truth.shape[0]):
        xy, yaw = belief.xy[b], belief.yaw[b]
        i, j = np.unravel_index(int(np.argmax(xy)), xy.shape)
        ti, tj = int(X.index(truth[b, 0])), int(Y.index(truth[b, 1]))
        mask = np.zeros(xy.shape, bool)
        for ci, cj in zip(X.index(ctx[b, :, 0]), Y.index(ctx[b, :, 1]), strict=True):
            mask[max(ci - 1, 0):ci + 2, max(cj - 1, 0):cj + 2] = True
        ymask = np.zeros(yaw.shape, bool)
        for k in YAW.index(ctx[b, :, 3]):
            ymask[[(k - 1) % 360, k, (k + 1) % 360]] = True
        k, tk = int(np.argmax(yaw)), int(YAW.index(truth[b, 3]))
        err = float(wrap_degrees(YAW.centres[k] - YAW.centres[tk]))
        out.append({"xy_sqerr": (X.centres[i] - X.centres[ti]) ** 2 + (Y.centres[j] - Y.centres[tj]) ** 2,
                    "xy_logp_true": xy[ti, tj], "xy_ctx_logmass": np.log(np.exp(xy[mask]).sum()),
                    "yaw_err_deg": abs(err), "yaw_logp_true": yaw[tk], "yaw_ctx_logmass": np.log(np.exp(yaw[ymask]).sum())})
    return out


def test_batch_scores_match_one_episode_at_a_time() -> None:
    from benchmark.checker import synthetic_batch
    from benchmark.metrics import score_batch, score_episode

    rng = np.random.default_rng(3)
    batch, truth = synthetic_batch(b=6, k=20, seed=3)
    ctx = batch.context_poses.copy()
    ctx[0, :, :2] = [-0.999, 0.999]  # context at the grid's corner: its 3x3 cells are clipped, and all the same
    ctx[1, :, 3] = 179.7             # context yaws at the wrap: cells 359, 0 and 358
    belief = PoseBelief.from_logits(xy=rng.normal(size=(6, 100, 100)) * 3, yaw=rng.normal(size=(6, 360)) * 3)
    got = score_batch(belief, truth, ctx, position_scale=20.0)
    for g, want in zip(got, _reference_scores(belief, truth, ctx), strict=True):
        for key, v in want.items():
            assert g[key] == pytest.approx(v, rel=1e-12, abs=1e-12), key
    assert score_episode(belief.select(2), truth[2], ctx[2], 20.0) == got[2]


def test_search_maps_are_the_normalized_likelihoods_of_the_grid() -> None:
    from baselines.nearest_view import NearestView
    from benchmark.belief import log_normalize
    from benchmark.checker import synthetic_batch
    from benchmark.search import XY_BLOCK, SearchPlan, conditioning_of, grid_search, search_scores

    model = NearestView()
    batch, truth = synthetic_batch(b=3, k=5, seed=1)
    gx, gy = np.meshgrid(X.centres, Y.centres, indexing="ij")
    cand = np.repeat(truth[:, None], 10000, 1)
    cand[:, :, 0], cand[:, :, 1] = gx.ravel(), gy.ravel()
    direct = log_normalize(model.log_likelihood(model.encode(batch), batch, cand).reshape(3, 100, 100), (1, 2))
    full = grid_search(model, batch, truth, SearchPlan("full", chunk=777))
    assert np.allclose(full.xy, direct, rtol=0, atol=1e-12)
    # The harness's way (conditioning without the searched columns) gives the same maps, whatever the chunk.
    cond = search_scores(model, batch, conditioning_of(truth), "full").belief()
    assert np.allclose(cond.xy, full.xy, rtol=0, atol=1e-12) and np.allclose(cond.yaw, full.yaw, rtol=0, atol=1e-12)
    # Coarse: every cell of a refined block has its own score, others their block centre's.
    s = search_scores(model, batch, conditioning_of(truth), SearchPlan("coarse", chunk=100))
    coarse = s.belief().xy
    raw = model.log_likelihood(model.encode(batch), batch, cand).reshape(3, 100, 100)
    for b in range(3):
        refined = np.zeros(10000, bool)
        refined[s.xy_cells[b]] = True
        shift = coarse[b].ravel()[s.xy_cells[b][0]] - raw[b].ravel()[s.xy_cells[b][0]]
        assert np.allclose(coarse[b].ravel()[refined], raw[b].ravel()[refined] + shift, atol=1e-9)
        blocks = np.repeat(np.repeat(s.xy[b].reshape(25, 25), XY_BLOCK, 0), XY_BLOCK, 1).ravel()
        assert np.allclose(coarse[b].ravel()[~refined], blocks[~refined] + shift, atol=1e-9)


def test_results_file_is_the_json_of_its_content_after_a_resume(bench_data: Path, tmp_path: Path) -> None:
    # results.json splices in the episodes' JSON written for partial.jsonl, including episodes read back
    # from a partial file: it must be exactly the compact JSON of what it holds.
    first = run(BenchConfig("uniform", bench_data, out=tmp_path, figures=0, contexts=(5, 10)))
    lines = tmp_path / "uniform" / "partial.jsonl"
    res = json.loads(first.read_text())
    assert first.read_text() == json.dumps(res, separators=(",", ":")) and not lines.exists()
    # A resumed run: keep the k=5 episodes in a partial file, drop results.json, run again.
    keep = [json.dumps(res["header"])] + [partial_line(json.dumps(e)) for e in res["episodes"] if e["k"] == 5]
    first.unlink()
    lines.write_text("\n".join(keep) + "\n")
    again = run(BenchConfig("uniform", bench_data, out=tmp_path, figures=0, contexts=(5, 10)))
    res2 = json.loads(again.read_text())
    assert again.read_text() == json.dumps(res2, separators=(",", ":"))
    assert res2["episodes"] == res["episodes"] and res2["timing"]["episodes_scored_now"] == len(res["episodes"]) // 2
