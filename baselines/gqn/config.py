"""The settings of a training run: one frozen dataclass, the single source of ``mcloc-train``'s options
(:mod:`.cli` builds them from its fields), the run's checks and identity (:mod:`.train`), and a bundle card's
training command (:mod:`.bundled`). Light to import: no torch."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from mcloc.errors import McLocError
from mcloc.files import not_a_file
from mcloc.precision import CHOICES as PRECISIONS
from mcloc.precision import resolve

from .presets import MODELS, PRESETS, preset

PAPER_ANNEAL = 300_000 / 4_000_000
SIGMA_END = 0.3   # the output sigma after the annealing (the paper's), and the generative plugins' at scoring


class TrainError(McLocError, ValueError):
    """Bad training arguments or state (the message names the option or file)."""


def opt(help: str, card: str | None = None) -> dict[str, Any]:
    """Field metadata of a :class:`TrainConfig` setting that ``mcloc-train`` takes as an option."""
    return {"help": help, "card": card}


CHOICES = {"model": MODELS, "preset": tuple(PRESETS), "precision": PRECISIONS}


MAX_LR = 1.0  # Adam's step is about lr per weight: above 1 every run diverges


@dataclass(frozen=True)
class TrainConfig:
    """A run's settings. Frozen: :meth:`resolved` fills in what the run decides when it starts (the context
    range, the precision, the preset's sizes, the sigma schedule) and checks every value, once; the run then
    uses that config unchanged, and the checkpoint records it."""

    # ``opt(help, card=...)``: an mcloc-train option (its flag is the name with dashes); ``card``: "always" or
    # "set" (when not the default) puts it in a bundle card's training command (baselines.gqn.bundled)
    model: str = field(metadata=opt("the model to train (required to train)", "always"))
    preset: str = field(default="small", metadata=opt("network sizes (baselines.gqn.presets)", "always"))
    data: str = field(default="data", metadata=opt("dataset folder made by mcloc-gen (its train split is used)",
                                                   "always"))
    out: str = field(default="", metadata=opt("run folder [default: runs/MODEL]", "always"))
    iterations: int = field(default=10_000, metadata=opt("", "always"))
    batch: int = field(default=36, metadata=opt("global batch (split over torchrun processes)", "always"))
    lr: float = field(default=5e-4, metadata=opt("", "always"))
    seed: int = field(default=0, metadata=opt("", "always"))
    context: int = field(default=20, metadata=opt("context images per example", "always"))
    context_min: int = field(default=0, metadata=opt(
        "draw the context size per iteration from [context-min, context] (0: always context, the paper)", "set"))
    sigma_start: float = 1.5
    sigma_end: float = SIGMA_END
    anneal_iterations: int = field(default=0, metadata=opt(
        "iterations over which the output sigma anneals 1.5 -> 0.3 (0: 7.5% of --iterations, the paper's 300K of "
        "4M; a resumed run keeps its own)"))     # on the card for generative runs whose schedule is not the default
    kl_weight: float = field(default=1.0, metadata=opt(
        "generative: the weight of the KL term in the training loss (1: the ELBO; above 1 makes information in the "
        "latents dearer than information from the context; scoring always uses the ELBO)", "set"))
    rank_weight: float = field(default=0.0, metadata=opt(
        "generative: add this weight times softplus(the ELBO at a displaced pose of the target less the ELBO at its "
        "true pose), posterior means, to the loss (0: the ELBO alone, the paper); the displacement in x, y is "
        "0.15-0.6 units, where the far misses land (docs/models.md, section 7)", "set"))
    init: str = field(default="", metadata=opt(
        "start from this checkpoint's or bundle's weights (same model; parameters a new recipe key adds, e.g. "
        "gen_variance's head, keep their initialization; the optimizer starts fresh)", "set"))
    val_scenes: int | None = field(default=None, metadata=opt(
        "train scenes held back for validation [default: 100, or half the train split where that is fewer]",
        "always"))
    val_every: int = field(default=500, metadata=opt(""))
    val_batches: int = 4
    checkpoint_every: int = field(default=500, metadata=opt(""))
    log_every: int = field(default=10, metadata=opt(""))
    precision: str = field(default="auto", metadata=opt(
        "auto: bf16 where the device computes it natively (CUDA, AMX, AVX-512 BF16), else fp32; the run records "
        "the choice", "always"))
    device: str = field(default="cpu", metadata=opt("cpu or cuda[:N]"))
    threads: int = field(default=0, metadata=opt("PyTorch threads (0: its default)", "set"))
    compile: bool = field(default=False, metadata=opt(
        "torch.compile the training step (faster after a first compiling step; docs/models.md)"))
    sizes: dict[str, int] = field(default_factory=dict)   # filled from the preset by resolved()

    # Keys that may differ when a run is resumed (they do not change what is computed).
    RESUMABLE = ("iterations", "data", "out", "val_every", "checkpoint_every", "log_every", "device", "threads",
                 "compile")

    def resolved(self) -> TrainConfig:
        """The checked config with its defaults decided (raises :class:`TrainError` naming the option)."""
        self._check()
        try:
            precision = resolve(self.precision, self.device)
        except ValueError as e:
            raise TrainError(f"--{e}") from None
        return replace(self, context_min=self.context_min or self.context, precision=precision,
                       sizes=preset(self.preset).to_dict(),
                       anneal_iterations=self.anneal_iterations or default_anneal(self.iterations))

    def _check(self) -> None:
        if self.model not in MODELS:
            raise TrainError(f"--model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.preset not in PRESETS:
            raise TrainError(f"--preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        for name in ("iterations", "batch", "val_every", "checkpoint_every", "log_every", "val_batches"):
            if getattr(self, name) < 1:
                raise TrainError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.context_min and not 1 <= self.context_min <= self.context:
            raise TrainError(f"--context-min must be in [1, --context={self.context}], got {self.context_min}")
        if self.anneal_iterations < 0:
            raise TrainError(f"--anneal-iterations must be >= 0, got {self.anneal_iterations}")
        if self.threads < 0:
            raise TrainError(f"--threads must be >= 0, got {self.threads}")
        if not 0 < self.kl_weight <= 100:  # also refuses NaN and inf
            raise TrainError(f"--kl-weight must be in (0, 100], got {self.kl_weight}")
        if not 0 <= self.rank_weight <= 100:
            raise TrainError(f"--rank-weight must be in [0, 100], got {self.rank_weight}")
        if not 0 < self.lr <= MAX_LR:  # also refuses NaN and inf
            raise TrainError(f"--lr must be in (0, {MAX_LR}], got {self.lr}")
        if not 0 <= self.seed < 2**63:
            raise TrainError(f"--seed must be in [0, 2^63), got {self.seed}")
        why = not_a_file(Path(self.init), "checkpoint file") if self.init else None
        if why:
            raise TrainError(f"--init {self.init} {why}")
        if self.val_scenes is not None and self.val_scenes < 1:
            raise TrainError(f"--val-scenes must be >= 1 (validation needs held-back scenes), got {self.val_scenes}")

    def identity(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: v for k, v in d.items() if k not in self.RESUMABLE}


def default_anneal(iterations: int) -> int:
    """The sigma annealing length of a run started with ``--iterations`` and no ``--anneal-iterations``."""
    return max(1, round(PAPER_ANNEAL * iterations))
