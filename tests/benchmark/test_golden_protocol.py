"""The protocol pinned by a golden file: episodes, frames, grids and metrics of mcloc-loc-v2.

Any change to how episodes are drawn, which frames they use, the episode frame, the grids or the metrics
fails here. If the change is meant, it is a new protocol: bump ``benchmark.episodes.PROTOCOL``, say what
changed in docs/benchmark.md, and rewrite the file with ``MCLOC_WRITE_GOLDEN=1 pytest <this file>``.
The metric values are computed on the tests' tiny generated dataset; its poses are pinned too, so a change
of the generator (not of the protocol) is told apart.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from benchmark.episodes import POSITION_SCALE, PROTOCOL, EpisodeSource, episode_specs
from benchmark.grids import GRIDS
from benchmark.harness import BenchConfig, run

HERE = Path(__file__).parent
GOLDEN = HERE / "golden" / "protocol_mcloc-loc-v2.json"
PLUGINS = HERE / "plugins_for_tests.py"
MODELS = ("oracle", "uniform", "context_prior")


def _digest(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, separators=(",", ":")).encode()).hexdigest()


def _episodes(specs: list) -> list[list]:
    return [[s.k, s.scene, list(s.context), s.target] for s in specs]


def _current(bench_data: Path, tmp_path: Path) -> dict:
    src = EpisodeSource(bench_data)
    specs = src.specs()
    poses = src.data.split_poses("test", raw=True)
    metrics = {}
    for m in MODELS:
        spec, cfg = (f"{PLUGINS}:Oracle", {"data": str(bench_data)}) if m == "oracle" else (m, None)
        res = json.loads(run(BenchConfig(spec, bench_data, out=tmp_path, config=cfg, figures=0)).read_text())
        metrics[m] = {k: {name: v["value"] for name, v in agg.items() if isinstance(v, dict)}
                      for k, agg in res["per_context"].items()}
    return {
        "protocol": PROTOCOL,
        "position_scale": POSITION_SCALE,
        "grids": {n: [g.lo, g.hi, g.n, g.periodic] for n, g in GRIDS.items()},
        "full_split_episodes_sha256": _digest(_episodes(episode_specs(1000, 100))),
        "tiny_dataset_test_poses_sha256": hashlib.sha256(np.ascontiguousarray(poses).tobytes()).hexdigest(),
        "tiny_episodes": _episodes(specs),
        "tiny_episode_frame_truths": [src.poses([s])[0, -1].round(12).tolist() for s in specs],
        "metrics": metrics,
    }


def test_the_protocol_matches_its_golden_file(bench_data: Path, tmp_path: Path) -> None:
    now = _current(bench_data, tmp_path)
    if os.environ.get("MCLOC_WRITE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(now, indent=1) + "\n")
    gold = json.loads(GOLDEN.read_text())
    assert now["protocol"] == gold["protocol"], "a new protocol version needs a new golden file"
    for key in ("position_scale", "grids", "full_split_episodes_sha256", "tiny_episodes"):
        assert now[key] == gold[key], f"{key} changed: that is a new protocol (see this module's docstring)"
    assert now["tiny_dataset_test_poses_sha256"] == gold["tiny_dataset_test_poses_sha256"], (
        "the tests' tiny dataset changed (the generator, not the protocol): rewrite the golden file")
    assert np.allclose(now["tiny_episode_frame_truths"], gold["tiny_episode_frame_truths"], rtol=0, atol=1e-12)
    for m in MODELS:
        for k, vals in gold["metrics"][m].items():
            assert now["metrics"][m][k].keys() == vals.keys(), (m, k)
            for name, v in vals.items():
                assert now["metrics"][m][k][name] == pytest.approx(v, rel=1e-9, abs=1e-12), (m, k, name)
