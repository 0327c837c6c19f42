"""The compute precision is chosen per machine: bf16 only where the device computes it natively, else fp32;
the run records the choice, and both paths compute the same maps up to bf16's rounding."""

from __future__ import annotations

import numpy as np
import pytest

from mcloc import precision


@pytest.mark.parametrize("flags,want", [({"avx2", "fma"}, "fp32"), ({"avx2", "amx_bf16", "amx_tile"}, "bf16"),
                                        ({"avx512f", "avx512_bf16"}, "bf16"), (set(), "fp32")])
def test_auto_picks_bf16_only_where_the_cpu_computes_it(flags: set, want: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))
    assert precision.resolve("auto", "cpu") == want
    assert precision.resolve("auto", "cuda:0") == "bf16"
    assert precision.resolve("fp32", "cpu") == "fp32" and precision.resolve("bf16", "cpu") == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.resolve("fp16")


def test_this_machines_flags_are_read() -> None:
    assert isinstance(precision.cpu_flags(), frozenset)
    assert precision.resolve("auto") == ("bf16" if precision.native_bf16() else "fp32")


@pytest.mark.parametrize("flags,want", [({"avx2"}, "fp32"), ({"amx_bf16"}, "bf16")])
def test_the_plugin_records_what_auto_chose_and_both_paths_agree(flags: set, want: str,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from baselines.learned import Disc
    from benchmark.episodes import EpisodeBatch

    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))
    loc = Disc(config={"preset": "tiny"})
    assert loc.config["precision"] == want
    fp32 = Disc(config={"preset": "tiny", "precision": "fp32"})
    rng = np.random.default_rng(0)
    batch = EpisodeBatch.of(rng.random((2, 3, 3, 32, 32), dtype=np.float32),
                            np.zeros((2, 3, 5)), rng.random((2, 3, 32, 32), dtype=np.float32))
    a, b = loc.localize(batch), fp32.localize(batch)
    for c in ("xy", "z", "yaw", "pitch"):
        assert np.allclose(getattr(a, c), getattr(b, c), atol=0.05 if want == "bf16" else 1e-6), c
