"""The training loop of ``mcloc-train``: Adam, batches of k context images and 1 target from random train scenes,
the negative ELBO (generative; output sigma annealed 1.5 -> 0.3 over the first 300K/4M of the run, as the paper
does over 4M iterations) or the summed NLL of the 4 maps (discriminative), a validation loss on held-back train
scenes, a JSONL log, atomic checkpoints, bit-exact resume and DistributedDataParallel under ``torchrun``.

Everything random is a function of (seed, iteration): the batch's scenes and frames, its context size and the
reparameterization noise (drawn for the whole global batch, then sliced per process), so one process and N
processes with the same global batch compute the same update, and a resumed run continues exactly.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Iterator
from dataclasses import MISSING, asdict, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from benchmark.belief import COMPONENTS
from mcloc.errors import McLocError
from mcloc.files import claim_output, folder_lock, make_folder, read_json, write_text_atomic
from mcloc.signals import stops_handled
from walker.shards import sha256

from . import checkpoint
from .config import TrainConfig, TrainError
from .data import Batch, TrainData
from .models import GENERATIVE, DiscriminativeGQN, autocast, build, set_precision
from .nets.mixture import param_groups
from .presets import preset
from .runlog import LOG, read_log

LAST = "last.pt"


def sigma_at(it: int, cfg: TrainConfig) -> float:
    """The output standard deviation at iteration ``it`` (0-based): linear from start to end, then constant."""
    n = max(cfg.anneal_iterations, 1)
    return cfg.sigma_end + (cfg.sigma_start - cfg.sigma_end) * max(0.0, 1.0 - it / n)


def context_at(it: int, cfg: TrainConfig) -> int:
    if cfg.context_min == cfg.context:
        return cfg.context
    return int(np.random.default_rng([cfg.seed, 2, it]).integers(cfg.context_min, cfg.context + 1))


RANK_NEAR, RANK_FAR = 0.15, 0.6   # --rank-weight: the displacement's range in x, y (episode-frame units)


def displaced(cfg: TrainConfig, b: Batch, it: int, validation: bool = False) -> torch.Tensor:
    """(B, 7): the batch's target poses moved in x, y by RANK_NEAR-RANK_FAR units in a uniform direction (one
    draw per example from ``cfg.seed`` and ``it``), z, yaw and pitch kept."""
    rng = np.random.default_rng([cfg.seed, 3, it, int(validation)])
    n = b.target_pose.shape[0]
    r = rng.uniform(RANK_NEAR, RANK_FAR, n)
    a = rng.uniform(0.0, 2 * np.pi, n)
    out = b.target_pose.clone()
    shift = torch.from_numpy(np.stack([r * np.cos(a), r * np.sin(a)], 1)).to(out.dtype)
    out[:, :2] += shift.to(out.device)
    return out


def _noise(cfg: TrainConfig, net: Any, it: int, n: int, validation: bool = False) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + it * 2 + int(validation))
    return [torch.randn((n, *net.latent_shape()), generator=g).to(dtype_of(cfg)) for _ in range(net.sizes.layers)]


class Distributed:
    """Rank and world size from ``torchrun``'s environment; one process when absent."""

    def __init__(self, device: str):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        if self.world > 1:
            import torch.distributed as dist

            if device == "cpu":
                dist.init_process_group("gloo")
                return
            if ":" in device:
                raise TrainError(f"--device {device} under torchrun: pass --device cuda, and each process takes the "
                                 "GPU of its LOCAL_RANK")
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))  # "cuda" is then this process's GPU
            # the gradients go by NCCL; the logged figures and the stop flag, CPU tensors, by gloo
            dist.init_process_group("cpu:gloo,cuda:nccl")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def mean(self, values: dict[str, float]) -> dict[str, float]:
        if self.world == 1:
            return values
        import torch.distributed as dist

        keys = sorted(values)
        t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
        dist.all_reduce(t)
        return {k: float(v) / self.world for k, v in zip(keys, t.tolist(), strict=True)}

    def any(self, flag: bool) -> bool:
        """Whether ``flag`` is set in any process (every process calls this at the same iterations)."""
        if self.world == 1:
            return flag
        import torch.distributed as dist

        t = torch.tensor([int(flag)], dtype=torch.int64)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item())

    def close(self) -> None:
        if self.world > 1:
            import torch.distributed as dist

            dist.destroy_process_group()


def losses(net: Any, model: str, b: Batch, sigma: float, noise: list[torch.Tensor] | bool,
           kl_weight: float = 1.0, rank_weight: float = 0.0,
           other7: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss to minimize (mean over the batch) and the figures to log (``loss`` and ``bits_per_dim``: the
    negative ELBO, whatever ``kl_weight`` and ``rank_weight`` (with ``other7``, displaced target poses, from
    :func:`displaced`) add to the minimized loss)."""
    if model in GENERATIVE:
        ranked = rank_weight > 0 and other7 is not None
        out = net(b.context_images, b.context_poses, b.target_image, b.target_pose, sigma, noise,
                  other7=other7 if ranked else None)
        ll, kl = out[0], out[1]
        nelbo = (kl.sum(1) - ll).mean()
        loss = nelbo if kl_weight == 1.0 else (kl_weight * kl.sum(1) - ll).mean()
        dims = b.target_image[0].numel()
        stats = {"loss": float(nelbo.detach()), "recon": float(-ll.detach().mean()), "kl": float(kl.detach().sum(1).mean()),
                 "bits_per_dim": float(nelbo.detach()) / (dims * math.log(2))}
        if ranked:
            margin = out[2]
            loss = loss + rank_weight * F.softplus(margin).mean()
            stats["rank_margin"] = float(margin.detach().mean())          # ELBO(displaced) - ELBO(true), nats
            stats["rank_wins"] = float((margin.detach() < 0).float().mean())  # the truth scored higher
        stats.update({f"kl_{i}": float(v) for i, v in enumerate(kl.detach().mean(0).tolist())})
        return loss, stats
    maps = net(b.context_images, b.context_poses, b.target_image)
    nll = DiscriminativeGQN.nll(maps, b.target_cells)
    loss = nll.sum(1).mean()
    stats = {"loss": float(loss.detach())}
    stats.update({f"nll_{c}": float(v) for c, v in zip(COMPONENTS, nll.detach().mean(0).tolist(), strict=True)})
    return loss, stats


def grad_norm(net: torch.nn.Module) -> float:
    """The L2 norm of the parameters' gradients, summed in float64."""
    return math.sqrt(sum(float(p.grad.double().pow(2).sum()) for p in net.parameters() if p.grad is not None))


def dtype_of(cfg: TrainConfig) -> torch.dtype:
    """The weights' and inputs' dtype: float64 for ``fp64``, else float32 (bf16 is autocast over fp32 weights)."""
    return torch.float64 if cfg.precision == "fp64" else torch.float32


def _autocast(cfg: TrainConfig) -> torch.autocast:
    return autocast(cfg.device, cfg.precision)


def _truncate_log(path: Path, upto: int) -> None:
    """Keep the log's records of iterations <= ``upto`` (a resumed run rewrites what followed)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            break  # a line cut by a kill
        if rec.get("iteration", 0) > upto:
            break
        keep.append(line)
    write_text_atomic(path, "".join(x + "\n" for x in keep))


def setup(given: TrainConfig, resume: bool,
          ) -> tuple[TrainConfig, Any, torch.optim.Optimizer, int, float, TrainData, list[list[Any]]]:
    """The run's config (:meth:`TrainConfig.resolved`; on ``--resume``, with the checkpoint's sigma schedule),
    the network and optimizer (fresh from the seed, or from ``OUT/last.pt``), the start iteration, the
    training wall time before it (seconds), the data and the run's compile segments."""
    cfg = given.resolved()
    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise TrainError(f"--out {out} is a file, not a folder")
    data = TrainData(cfg.data, val_scenes=cfg.val_scenes)
    cfg = replace(cfg, val_scenes=data.val_scenes)
    ck = out / LAST
    blob = None
    if resume:
        if not ck.exists():
            raise TrainError(f"--resume: {ck} does not exist (nothing to resume; drop --resume to start)")
        blob = checkpoint.load(ck, cfg.model, cfg.sizes)
        saved = blob["config"]
        kept = saved.get("anneal_iterations", 0)
        if given.anneal_iterations and given.anneal_iterations != kept:
            raise TrainError(f"--resume: {ck} anneals sigma over {kept} iterations, not "
                             f"--anneal-iterations {given.anneal_iterations} (drop the option to keep the run's own)")
        cfg = replace(cfg, anneal_iterations=kept)
        cfg_id, saved_id = cfg.identity(), {k: v for k, v in saved.items()
                                            if k not in (*cfg.RESUMABLE, "compile_segments")}
        for f in fields(TrainConfig):  # a setting added since the checkpoint was written: its default then
            if f.name in cfg_id and f.name not in saved_id and f.default is not MISSING:
                saved_id[f.name] = f.default
        cfg_id["fingerprint"] = data.fingerprint
        if cfg.init:
            cfg_id["init_sha256"] = _init_sha256(cfg)
        if saved_id.get("init_sha256"):  # the same starting weights, wherever the file lies now
            cfg_id.pop("init", None)
            saved_id.pop("init", None)
        if data.content_fingerprint and saved_id.get("content_fingerprint"):  # the same data, whatever the files
            cfg_id["content_fingerprint"] = data.content_fingerprint
            cfg_id.pop("fingerprint")
            saved_id.pop("fingerprint", None)
        else:
            saved_id.pop("content_fingerprint", None)
        # keys added since it was written; recipe keys only other models read
        saved_id["sizes"] = checkpoint.complete_sizes(saved_id.get("sizes"), cfg.model)
        cfg_id["sizes"] = checkpoint.complete_sizes(cfg_id.get("sizes"), cfg.model)
        diff = sorted(k for k in set(cfg_id) | set(saved_id) if cfg_id.get(k) != saved_id.get(k))
        if diff:
            detail = ", ".join(f"{k}: checkpoint {saved_id.get(k)!r} vs now {cfg_id.get(k)!r}" for k in diff)
            raise TrainError(f"--resume: {ck} was trained with other settings ({detail})")
        if blob["iteration"] > cfg.iterations:
            raise TrainError(f"--resume: {ck} is at iteration {blob['iteration']}, past --iterations {cfg.iterations}")
    elif ck.exists():
        raise TrainError(f"{ck} exists: pass --resume to continue that run, or choose another --out")
    else:
        _claim_run_files(out)
    torch.manual_seed(cfg.seed)
    net = set_precision(build(cfg.model, preset(cfg.preset)).to(cfg.device), cfg.precision)
    opt = torch.optim.Adam(param_groups(net, cfg.lr), lr=cfg.lr)
    start, wall = 0, 0.0
    if blob is None and cfg.init:
        start_from(net, cfg)
    if blob is not None:
        net.load_state_dict(blob["model"])
        opt.load_state_dict(blob["optimizer"])
        start = blob["iteration"]
        wall = float(blob["extra"].get("wall_s", 0.0))
    return cfg, net, opt, start, wall, data, compile_segments(None if blob is None else blob["config"], start,
                                                              cfg.compile)


def _init_sha256(cfg: TrainConfig) -> str:
    """The ``--init`` file's sha256 (:meth:`TrainConfig.resolved` has checked that it is a file)."""
    return sha256(Path(cfg.init))


def start_from(net: torch.nn.Module, cfg: TrainConfig) -> None:
    """Load ``--init``'s weights into ``net``: every parameter of the checkpoint must be one of ``net``'s with
    the same shape; ``net``'s own extra parameters (a recipe key the checkpoint lacks) keep their values."""
    try:
        blob = checkpoint.load(cfg.init, cfg.model)
    except checkpoint.CheckpointError as e:
        raise TrainError(f"--init: {e}") from None
    own = net.state_dict()
    weights = blob["model"]
    foreign = sorted(k for k in weights if k not in own)
    shaped = sorted(k for k in weights if k in own and own[k].shape != weights[k].shape)
    if foreign or shaped:
        raise TrainError(f"--init {cfg.init} does not fit preset {cfg.preset!r}: "
                         + "; ".join(x for x in (f"parameters it lacks: {', '.join(foreign[:5])}" if foreign else "",
                                                  f"other shapes: {', '.join(shaped[:5])}" if shaped else "") if x))
    own.update({k: v.to(own[k].dtype) for k, v in weights.items()})
    net.load_state_dict(own)


def _is_run_config(path: Path) -> bool:
    try:
        d = read_json(path, "run config", limit=1 << 20)
    except McLocError:
        return False
    return isinstance(d, dict) and {"model", "fingerprint", "compile_segments"} <= set(d)


def _is_run_log(path: Path) -> bool:
    try:
        return bool(read_log(path.parent)) or path.stat().st_size == 0
    except McLocError:
        return False


def _claim_run_files(out: Path) -> None:
    """The output rule for a new run: its ``config.json`` and ``log.jsonl`` may replace only a run's own."""
    claim_output(out / "config.json", _is_run_config, "the config of an mcloc-train run")
    claim_output(out / LOG, _is_run_log, "the log of an mcloc-train run")


def compile_segments(saved: dict[str, Any] | None, start: int, compiled: bool) -> list[list[Any]]:
    """[[first iteration, compiled], ...]: where the run switched between eager and compiled steps. Compiled
    kernels round differently, so a run resumed with another ``--compile`` continues exactly from its
    checkpoint but differs from one that never switched; the card's command replays the segments."""
    if saved is None:
        return [[0, compiled]]
    segs = [x for x in recorded_segments(saved) if x[0] < start] or [[0, compiled]]
    if segs[-1][1] != compiled:
        segs.append([start, compiled])
    return segs


def recorded_segments(saved: dict[str, Any]) -> list[list[Any]]:
    """The compile segments a checkpoint's config records (one eager or compiled segment for a run that
    predates them)."""
    return [list(x) for x in saved.get("compile_segments", [[0, bool(saved.get("compile", False))]])]


def record_config(cfg: TrainConfig, data: TrainData, segments: list[list[Any]]) -> dict[str, Any]:
    content = {"content_fingerprint": data.content_fingerprint} if data.content_fingerprint else {}
    init = {"init_sha256": _init_sha256(cfg)} if cfg.init else {}
    return {**asdict(cfg), "fingerprint": data.fingerprint, **content, **init, "compile_segments": segments}


def validation(net: Any, cfg: TrainConfig, data: TrainData, sigma: float) -> dict[str, float]:
    """Mean losses over ``val_batches`` fixed batches of held-back scenes (the same batches every time)."""
    net.eval()
    acc: dict[str, float] = {}
    with torch.no_grad(), _autocast(cfg):
        for j in range(cfg.val_batches):
            b = data.batch(cfg.seed, j, cfg.batch, cfg.context, validation=True).to(cfg.device, dtype_of(cfg))
            noise = _noise(cfg, net, j, cfg.batch, validation=True) if cfg.model in GENERATIVE else False
            other = displaced(cfg, b, j, validation=True) if cfg.model in GENERATIVE and cfg.rank_weight else None
            _, s = losses(net, cfg.model, b, sigma, noise, cfg.kl_weight, cfg.rank_weight, other)
            for k, v in s.items():
                acc[k] = acc.get(k, 0.0) + v / cfg.val_batches
    net.train()
    return {f"val_{k}": v for k, v in acc.items()}


class Interrupted(KeyboardInterrupt):
    """Training stopped by Ctrl-C or SIGTERM; ``iteration``: that of the checkpoint it wrote (None: none was
    written, the run resumes from the last one)."""

    def __init__(self, iteration: int | None):
        super().__init__(f"interrupted at iteration {iteration}" if iteration is not None else "interrupted")
        self.iteration = iteration


REPEAT_S = 2.0  # a signal this soon after the first is the same stop (torchrun passes on the one its workers got)


@contextlib.contextmanager
def _stop_between_steps() -> Iterator[list[bool]]:
    """While inside, a first Ctrl-C (SIGINT) or SIGTERM only sets the flag it yields, so the step in progress
    finishes and the loop writes a checkpoint at it before it stops; one more than REPEAT_S seconds later
    interrupts at once. In the main thread, each signal over its default handler. Under torchrun a terminal's
    Ctrl-C, or Slurm's SIGTERM, reaches each process twice (from the signal's sender and from torchrun)."""
    flag, first = [False], [0.0]

    def note(signum: int, frame: Any) -> None:
        if not flag[0]:
            flag[0], first[0] = True, time.monotonic()
        elif time.monotonic() - first[0] > REPEAT_S:
            raise KeyboardInterrupt

    with stops_handled(note, only_over_default=True):
        yield flag


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Train to ``cfg.iterations``; returns the last logged record. Writes ``OUT/last.pt`` and ``OUT/log.jsonl``.
    One run per ``OUT`` at a time: the main process holds ``OUT/.lock``."""
    cfg.resolved()  # every value checked before the folder is made
    if int(os.environ.get("RANK", "0")) != 0:
        return _train(cfg, resume, progress)
    with folder_lock(make_folder(cfg.out, TrainError), "mcloc-train"):
        return _train(cfg, resume, progress)


def _train(cfg: TrainConfig, resume: bool, progress: bool) -> dict[str, Any]:
    from tqdm import tqdm

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    ddp = Distributed(cfg.device)
    try:
        cfg, net, opt, start, wall_before, data, segments = setup(cfg, resume)
        if cfg.batch % ddp.world:
            raise TrainError(f"--batch {cfg.batch} must be divisible by the {ddp.world} processes")
        out = Path(cfg.out)
        conf = record_config(cfg, data, segments)
        model = net
        if ddp.world > 1:
            model = torch.nn.parallel.DistributedDataParallel(net)
        compiled = None
        if cfg.compile:
            # one graph per context size (--context-min draws several); the annealing steps, each with another
            # sigma (a constant of the graph), run eagerly
            torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit,
                                                        cfg.context - cfg.context_min + 9)
            compiled = torch.compile(model, dynamic=False)
        log_path = out / LOG
        if ddp.main:
            out.mkdir(parents=True, exist_ok=True)
            for cut in out.glob(f"{LAST}.*tmp"):  # a checkpoint write cut by a kill
                cut.unlink(missing_ok=True)
            _truncate_log(log_path, start)
            (out / "config.json").write_text(json.dumps(conf, indent=1, sort_keys=True) + "\n")
        share = cfg.batch // ddp.world
        lo, hi = ddp.rank * share, (ddp.rank + 1) * share
        bar = tqdm(total=cfg.iterations, initial=start, disable=not (progress and ddp.main), unit="it",
                   dynamic_ncols=True)
        rec: dict[str, Any] = {}
        log = open(log_path, "a") if ddp.main else None  # noqa: SIM115 - closed in finally
        t_start = time.perf_counter() - wall_before
        with _stop_between_steps() as signalled:
            try:
                for it in range(start, cfg.iterations):
                    t0 = time.perf_counter()
                    k = context_at(it, cfg)
                    full = data.batch(cfg.seed, it, cfg.batch, k)
                    b = full.slice(lo, hi).to(cfg.device, dtype_of(cfg))
                    noise: list[torch.Tensor] | bool = False
                    if cfg.model in GENERATIVE:
                        noise = [n[lo:hi] for n in _noise(cfg, net, it, cfg.batch)]
                    other7 = None
                    if cfg.model in GENERATIVE and cfg.rank_weight:
                        other7 = displaced(cfg, full, it)[lo:hi].to(cfg.device, dtype_of(cfg))
                    t_data = time.perf_counter() - t0
                    sigma = sigma_at(it, cfg)
                    step = compiled if compiled is not None and it >= cfg.anneal_iterations else model
                    with _autocast(cfg):
                        loss, stats = losses(step, cfg.model, b, sigma, noise, cfg.kl_weight, cfg.rank_weight,
                                             other7)
                    if ddp.any(not bool(torch.isfinite(loss.detach()))):  # before the step spoils the weights
                        raise TrainError(f"the loss is not finite at iteration {it + 1} (--lr {cfg.lr}): training "
                                         f"stopped; {out / LAST} holds the last checkpoint written before it, if any")
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    dt = time.perf_counter() - t0
                    done = it + 1
                    if done % cfg.log_every == 0 or done == cfg.iterations or done % cfg.val_every == 0:
                        stats["grad_norm"] = grad_norm(net)    # after DDP's all-reduce: the global batch's gradient
                        stats = ddp.mean(stats)  # every process takes this branch at the same iterations
                        rec = {"iteration": done, **stats, "sigma": sigma, "lr": opt.param_groups[0]["lr"], "k": k,
                               "compiled": step is compiled,
                               "iter_s": dt, "data_s": t_data, "wall_s": time.perf_counter() - t_start}
                        if done % cfg.val_every == 0 or done == cfg.iterations:
                            rec.update(validation(net, cfg, data, sigma))
                        if log is not None:
                            log.write(json.dumps(rec) + "\n")
                            log.flush()
                        bar.set_postfix(loss=f"{stats['loss']:.4g}", k=k)
                    bar.update(1)
                    due = done % cfg.checkpoint_every == 0 or done == cfg.iterations
                    stop = ddp.any(signalled[0])  # under DDP all processes stop after the same step
                    if ddp.main and (due or stop):
                        checkpoint.save(out / LAST, net.state_dict(), conf, done, opt.state_dict(),
                                        extra={"wall_s": time.perf_counter() - t_start})
                    if stop and done < cfg.iterations:
                        raise Interrupted(done)
            finally:
                bar.close()
                if log is not None:
                    log.close()
        return rec
    finally:
        ddp.close()

