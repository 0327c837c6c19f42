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


def test_the_cpu_named_beside_figures_tells_generations_apart(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two EPYCs Linux calls "AMD EPYC" alike are told apart by family and model, read from whole keys ("model"
    is not "model name", whichever comes first); without /proc/cpuinfo, the platform's name."""
    info = tmp_path / "cpuinfo"
    monkeypatch.setattr(precision, "CPUINFO", info)
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\ncpu family\t: 23\n"
                    "model\t\t: 1\nflags\t\t: fpu avx2 fma\n\nprocessor\t: 1\nmodel name\t: AMD EPYC\n")
    assert precision.cpu_model() == "AMD EPYC (family 23, model 1)"
    info.write_text(info.read_text().replace("model\t\t: 1", "model\t\t: 49"))
    assert precision.cpu_model() == "AMD EPYC (family 23, model 49)"
    info.write_text("model name\t: Some CPU\n")
    assert precision.cpu_model() == "Some CPU"
    info.unlink()
    import platform
    assert precision.cpu_model() == (platform.processor() or platform.machine())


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


@pytest.mark.parametrize("model", ["gen", "gen_att", "disc", "disc_att"])
def test_the_matching_recipes_run_in_bf16_as_in_fp32(model: str) -> None:
    """Each model at ``tiny_match`` (its matching recipe: the readers, the panorama, the yaw bins), the same
    seeded weights in both precisions. Discriminative: bf16's maps are normalized to float32's rounding, as
    fp32's are (the mixture of kernel maps runs in fp32 under autocast: in bf16 its sums drifted 2.4e-3 off
    one, past the harness's 1e-3). Generative: the log-likelihoods (about 650 nats) agree within 1 nat (0.08
    measured; the output layer runs in fp32) and so rank candidates that differ by more alike."""
    from baselines.learned import Disc, DiscAtt, Gen, GenAtt
    from benchmark.checker import synthetic_batch

    cls = {"gen": Gen, "gen_att": GenAtt, "disc": Disc, "disc_att": DiscAtt}[model]
    lo, hi = (cls(config={"preset": "tiny_match", "precision": p}) for p in ("bf16", "fp32"))
    assert lo.config["precision"] == "bf16" and hi.config["precision"] == "fp32"
    batch, _ = synthetic_batch(2, 5)
    if model.startswith("gen"):
        rng = np.random.default_rng(0)
        poses = np.stack([rng.uniform(-1, 1, (2, 16)), rng.uniform(-1, 1, (2, 16)), np.zeros((2, 16)),
                          rng.uniform(-180, 180, (2, 16)), np.zeros((2, 16))], -1)
        a = lo.log_likelihood(lo.encode(batch), batch, poses)
        b = hi.log_likelihood(hi.encode(batch), batch, poses)
        assert np.isfinite(a).all() and np.abs(a - b).max() < 1.0
        apart = np.abs(b[:, :, None] - b[:, None, :]) > 2.0
        assert (np.sign(a[:, :, None] - a[:, None, :]) == np.sign(b[:, :, None] - b[:, None, :]))[apart].all()
    else:
        for loc in (lo, hi):
            loc.localize(batch).validate(2, atol=1e-5)


@pytest.mark.parametrize("flags,device,want", [({"avx2"}, "cpu", 128), ({"amx_bf16"}, "cpu", 1024),
                                               ({"avx2"}, "cuda", 1024)])
def test_the_generative_chunk_follows_the_machine(flags: set, device: str, want: int,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """By default ``rows`` is 128 candidates per pass for fp32 on a CPU (1.4-1.55x faster there than 1024,
    perf/gqn_rows.py) and 1024 on the bf16 paths; the run records the number; a bad one is refused."""
    from baselines.learned import Gen, resolve_rows
    from benchmark.api import LocalizerError

    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))
    assert resolve_rows("auto", precision.resolve("auto", device), device, "gen") == want
    assert resolve_rows(7, "fp32", device, "gen") == 7
    for bad in (0, -3, 2.5, True, "many"):
        with pytest.raises(LocalizerError, match="'rows' must be 'auto' or an integer >= 1"):
            resolve_rows(bad, "fp32", device, "gen")
    if device == "cpu":
        assert Gen(config={"preset": "tiny"}).config["rows"] == want
        assert Gen(config={"preset": "tiny", "rows": 5}).config["rows"] == 5
        with pytest.raises(LocalizerError, match="'rows'"):
            Gen(config={"preset": "tiny", "rows": 0})


def test_the_generative_chunk_never_changes_a_score() -> None:
    """The default chunk and one of 5 candidates give the same scores, within the checker's chunking rule (fp32
    rounding of ~600-nat sums)."""
    from baselines.learned import Gen
    from benchmark.checker import ATOL, RTOL, synthetic_batch

    auto = Gen(config={"preset": "tiny", "precision": "fp32"})
    fixed = Gen(config={"preset": "tiny", "precision": "fp32", "rows": 5})
    batch, _ = synthetic_batch(2, 3)
    rng = np.random.default_rng(0)
    poses = np.stack([rng.uniform(-1, 1, (2, 300)), rng.uniform(-1, 1, (2, 300)), np.zeros((2, 300)),
                      rng.uniform(-180, 180, (2, 300)), np.zeros((2, 300))], -1)
    a = auto.log_likelihood(auto.encode(batch), batch, poses)
    b = fixed.log_likelihood(fixed.encode(batch), batch, poses)
    assert np.allclose(a, b, rtol=RTOL, atol=ATOL)
