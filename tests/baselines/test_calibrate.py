"""The likelihood temperature: the plugin divides its ELBO by it; the fit on validation scenes scores exactly what
the coarse search of a plugin with that temperature scores; a bundle carries the fit and the plugin uses it
unless its config says otherwise; the fit goes the right way; refusals are one line with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines.gqn import calibrate as cal
from baselines.gqn.bundled import bundle
from baselines.gqn.train import TrainConfig, train
from baselines.learned import Gen
from benchmark.episodes import EpisodeSource
from benchmark.grids import YAW, X, Y
from benchmark.search import XY_BLOCK, YAW_BLOCK, SearchScores, conditioning_of, search_scores

TRAIN = [sys.executable, "-m", "baselines.gqn.cli"]


@pytest.fixture(scope="module")
def gen_run(train_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cal") / "gen"
    train(TrainConfig(model="gen", preset="tiny", data=str(train_data), out=str(out), iterations=3, batch=4,
                      context=3, val_scenes=2, val_every=3, val_batches=1, checkpoint_every=3, log_every=1,
                      precision="fp32"), progress=False)
    return out


def _plugin(ck: Path, **config: object) -> Gen:
    g = Gen({"preset": "tiny", "precision": "fp32", **config})
    g.load_checkpoint(ck)
    return g


def test_fit_scores_what_the_coarse_search_at_that_temperature_scores(gen_run: Path, train_data: Path,
                                                                       tmp_path: Path) -> None:
    ck = gen_run / "last.pt"
    res = cal.calibrate(ck, train_data, episodes=2, contexts=(3, 5), precision="fp32")
    assert res["validation_scenes"] == [2, 3] and res["checkpoint_sha256"] and set(res["temperature"]) == {"3", "5"}
    source = EpisodeSource(train_data, split="train")
    t = 4.0
    for k in (3, 5):
        specs = cal.validation_specs(2, 2, source.frames, 2, (k,))
        assert {s.scene for s in specs} == {2, 3}  # the validation scenes only
        poses = source.poses(specs)
        scores = search_scores(_plugin(ck, temperature=t), source.batch(specs), conditioning_of(poses[:, -1]),
                               "coarse")
        direct = cal.objective([cal.Scored(scores, poses[:, -1], poses[:, :-1], k)], 1.0)[k]
        curve = {row[0]: row[1:] for row in res["per_k"][str(k)]["curve"]}
        assert curve[t] == [direct["xy_logp"], direct["yaw_logp"]]  # exactly: the same scores, the same cells
        at_fit = res["per_k"][str(k)]["at_fit"]
        assert at_fit["sum"] == max(a + b for a, b in curve.values())

    # a bundle carries the fit; the plugin uses it unless the config names a temperature
    (tmp_path / "cal.json").write_text(json.dumps(res))
    b = bundle(gen_run, tmp_path / "w", "mcloc-gen ...", None, tmp_path / "cal.json")
    card = json.loads((tmp_path / "w" / "gen-tiny.json").read_text())
    assert card["calibration"]["temperature"] == res["temperature"]
    source_test = EpisodeSource(train_data)
    specs = source_test.specs(contexts=(3, 7))[:1] + source_test.specs(contexts=(7,))[:1]
    for spec in specs:
        batch = source_test.batch([spec])
        poses = np.array([[[0.1, -0.2, 0.0, 30.0, 0.0], [0.3, 0.1, 0.0, -90.0, 0.0]]])
        raw = _plugin(b, temperature=1.0)
        ll1 = raw.log_likelihood(raw.encode(batch), batch, poses)
        default = _plugin(b)
        want = cal.temperature_at(res["temperature"], spec.k)
        assert np.array_equal(default.log_likelihood(default.encode(batch), batch, poses), ll1 / want)
        two = _plugin(b, temperature=2.0)
        assert np.array_equal(two.log_likelihood(two.encode(batch), batch, poses), ll1 / 2.0)
    t3, t5 = res["temperature"]["3"], res["temperature"]["5"]
    assert cal.temperature_at(res["temperature"], 7) == pytest.approx(t5)  # beyond the fitted sizes: the nearest
    assert min(t3, t5) <= cal.temperature_at(res["temperature"], 4) <= max(t3, t5)


def _synthetic(truth_at_best: bool) -> cal.Scored:
    """Coarse scores of 4 episodes (k = 5) whose truth sits in the best-scoring cell or in the worst one."""
    rng = np.random.default_rng(0)
    b = 4
    xy, yaw = rng.normal(0, 3, (b, 625)), rng.normal(0, 3, (b, 36))
    block0 = (np.arange(XY_BLOCK)[:, None] * Y.n + np.arange(XY_BLOCK)).ravel()
    xy_cells = np.tile(block0, (b, 1))         # block 0's cells "refined"
    yaw_cells = np.tile(np.arange(YAW_BLOCK), (b, 1))
    xy_fine, yaw_fine = xy[:, :1].repeat(xy_cells.shape[1], 1), yaw[:, :1].repeat(YAW_BLOCK, 1)
    s = SearchScores("coarse", xy, yaw, xy_cells, xy_fine, yaw_cells, yaw_fine)
    lp = s.belief()
    truth = np.zeros((b, 5))
    for i in range(b):
        pick = np.argmax if truth_at_best else np.argmin
        fi, fj = np.unravel_index(pick(lp.xy[i]), lp.xy[i].shape)
        truth[i, 0], truth[i, 1], truth[i, 3] = X.centres[fi], Y.centres[fj], YAW.centres[pick(lp.yaw[i])]
    return cal.Scored(s, truth, np.zeros((b, 5, 5)), 5)


def test_the_fit_sharpens_maps_that_are_right_and_flattens_maps_that_are_wrong() -> None:
    assert cal.fit([_synthetic(True)])["temperature"]["5"] == cal.TEMPERATURES[0]
    assert cal.fit([_synthetic(False)])["temperature"]["5"] == cal.TEMPERATURES[-1]


def test_calibrate_refusals_are_one_line_errors_with_exit_2(gen_run: Path, train_data: Path, tmp_path: Path) -> None:
    disc = tmp_path / "d"
    train(TrainConfig(model="disc", preset="tiny", data=str(train_data), out=str(disc), iterations=1, batch=2,
                      context=3, val_scenes=1, val_batches=1, precision="fp32"), progress=False)
    with pytest.raises(cal.CalibrationError, match="only the generative models"):
        cal.calibrate(disc / "last.pt", train_data)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"model": "gen", "temperature": {"5": 2.0}, "checkpoint_sha256": "0" * 64}))
    r = subprocess.run([*TRAIN, "bundle", str(gen_run), "--dataset-command", "x", "--out", str(tmp_path / "w"),
                        "--calibration", str(other)], capture_output=True, text=True)
    assert r.returncode == 2 and "fitted on other weights" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "w").exists()
