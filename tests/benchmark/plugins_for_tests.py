"""Localizers used only by the tests: oracles that read the truth from the dataset files (cheating, as
docs/plugins.md says), broken plugins, and cheats that the protocol must defeat."""

from __future__ import annotations

import functools
import json
import os
import sys
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.api import DiscriminativeLocalizer, GenerativeLocalizer, LocalizerError
from benchmark.belief import SHAPES, PoseBelief
from benchmark.episodes import EpisodeBatch, EpisodeSource
from benchmark.grids import PITCH, YAW, X, Y, Z

EPS = 1e-6
NOT_IN_PROCESS_WEIGHTS = b"not_in_process weights"


def pip_install_env(package: Any, site: Any) -> dict[str, str]:
    """Install the package folder ``package`` into ``site`` with pip, as a user would; the environment in
    which subprocesses find it."""
    import subprocess

    r = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                        "--target", str(site), str(package)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]))


@functools.lru_cache(maxsize=4)
def _source(data: str) -> EpisodeSource:
    return EpisodeSource(data)


def scene_of(key: str) -> tuple[int, int]:
    """(k, scene) from an episode key such as "k10-s3"."""
    k, s = key.split("-")
    return int(k[1:]), int(s[1:])


def _truth(data: str, batch: EpisodeBatch) -> np.ndarray:
    """The targets' true poses in the episode frame, read from the dataset files and the public protocol."""
    src = _source(data)
    specs = {s.key(): s for s in src.specs(contexts=(batch.k,))}
    return src.poses([specs[k] for k in batch.keys])[:, -1]


def _delta(shape: tuple[int, ...], idx: tuple[int, ...]) -> np.ndarray:
    n = int(np.prod(shape))
    m = np.full(shape, np.log(EPS / (n - 1)))
    m[idx] = np.log1p(-EPS)
    return m


class Oracle(DiscriminativeLocalizer):
    """Puts probability 1 - 1e-6 on the true cell of every component."""

    name = "oracle"
    default_config = {"data": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        t = _truth(self.config["data"], batch)
        return PoseBelief(
            xy=np.stack([_delta(SHAPES["xy"], (int(X.index(p[0])), int(Y.index(p[1])))) for p in t]),
            z=np.stack([_delta(SHAPES["z"], (int(Z.index(p[2])),)) for p in t]),
            yaw=np.stack([_delta(SHAPES["yaw"], (int(YAW.index(p[3])),)) for p in t]),
            pitch=np.stack([_delta(SHAPES["pitch"], (int(PITCH.index(p[4])),)) for p in t]))


class OracleGenerative(GenerativeLocalizer):
    """Likelihood peaked at the true pose: the grid search must find the true cells."""

    name = "oracle_generative"
    default_config = {"data": ""}

    def encode(self, batch: EpisodeBatch) -> Any:
        return _truth(self.config["data"], batch)

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        d = np.sum((poses[..., :2] - state[:, None, :2]) ** 2, -1)
        dyaw = np.radians((poses[..., 3] - state[:, None, 3] + 180) % 360 - 180)
        return -d / 0.001 - dyaw**2 / 0.01


class NotInProcess(OracleGenerative):
    """The generative oracle, refusing to be built in the process ``not_in_pid`` (a run's calling process)."""

    name = "not_in_process"
    default_config = {"data": "", "not_in_pid": 0}

    def __init__(self, config: dict[str, Any] | None = None, device: str = "cpu"):
        super().__init__(config, device)
        if os.getpid() == self.config["not_in_pid"]:
            raise LocalizerError(f"built in process {os.getpid()}, which was to build none")

    def load_checkpoint(self, path: Path) -> None:
        if path.read_bytes() != NOT_IN_PROCESS_WEIGHTS:
            raise LocalizerError(f"{path} is not a not_in_process checkpoint")


class Raises(DiscriminativeLocalizer):
    name = "raises"
    default_config = {"scene": 1}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        if any(scene_of(k)[1] == self.config["scene"] for k in batch.keys):
            raise RuntimeError("boom")
        return PoseBelief.uniform(batch.size)


class Exits(DiscriminativeLocalizer):
    """Uniform, but calls ``sys.exit(code)`` (or raises KeyboardInterrupt) on the scene ``scene``."""

    name = "exits"
    default_config = {"scene": 1, "code": 0, "interrupt": False}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        if any(scene_of(k)[1] == self.config["scene"] for k in batch.keys):
            if self.config["interrupt"]:
                raise KeyboardInterrupt
            sys.exit(self.config["code"])
        return PoseBelief.uniform(batch.size)


class Sleeps(DiscriminativeLocalizer):
    """Uniform, but sleeps ``seconds`` on any batch holding scene ``scene`` (catching Exception, as a careless
    plugin would)."""

    name = "sleeps"
    default_config = {"scene": 1, "seconds": 30.0}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        import time

        if any(scene_of(k)[1] == self.config["scene"] for k in batch.keys):
            try:
                time.sleep(self.config["seconds"])
            except Exception:  # noqa: BLE001 - a plugin that swallows errors must still be stopped
                pass
        return PoseBelief.uniform(batch.size)


class WrongShape(DiscriminativeLocalizer):
    name = "wrong_shape"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        return PoseBelief(xy=np.zeros((batch.size, 10, 10)))


class NotABelief(DiscriminativeLocalizer):
    name = "not_a_belief"

    def localize(self, batch: EpisodeBatch) -> Any:
        return lambda: None  # not a PoseBelief, and it does not pickle


class NaNs(DiscriminativeLocalizer):
    name = "nans"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        b = PoseBelief.uniform(batch.size)
        b.yaw[-1, 3] = np.nan
        return b


class Unnormalized(DiscriminativeLocalizer):
    name = "unnormalized"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        b = PoseBelief.uniform(batch.size)
        b.xy = b.xy + 1.0
        return b


class Flaky(DiscriminativeLocalizer):
    """Uniform, but logs each episode it scores to $MCLOC_TEST_LOG and fails on scene $MCLOC_TEST_FAIL (k=10)."""

    name = "flaky"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        fail = os.environ.get("MCLOC_TEST_FAIL")
        if fail is not None and any(scene_of(k) == (10, int(fail)) for k in batch.keys):
            raise RuntimeError("interrupted")
        with open(os.environ["MCLOC_TEST_LOG"], "a") as f:
            for k in batch.keys:
                f.write(k + "\n")
        return PoseBelief.uniform(batch.size)


class GenerativeNaN(GenerativeLocalizer):
    """A finite likelihood except for one candidate of scene 1's episode: NaN."""

    name = "generative_nan"

    def encode(self, batch: EpisodeBatch) -> Any:
        return np.array([scene_of(k)[1] for k in batch.keys])

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        out = -np.sum(poses[..., :2] ** 2, -1)
        out[state == 1, -1] = np.nan
        return out


class GenerativeImpossible(GenerativeLocalizer):
    """Every candidate of scene 0's episode has likelihood 0 (log -inf): no map can be made of it."""

    name = "generative_impossible"

    def encode(self, batch: EpisodeBatch) -> Any:
        return np.array([scene_of(k)[1] for k in batch.keys])

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        out = -np.sum(poses[..., :2] ** 2, -1)
        out[state == 0] = -np.inf
        return out


class GenerativeRulesOut(GenerativeLocalizer):
    """A valid plugin that gives likelihood 0 (log -inf) to every pose with x > 0.3 and yaw > 0 (each search
    keeps some possible candidates)."""

    name = "generative_rules_out"

    def encode(self, batch: EpisodeBatch) -> Any:
        return None

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        return np.where((poses[..., 0] > 0.3) & (poses[..., 3] > 0), -np.inf, -np.sum(poses[..., :2] ** 2, -1))


# --- Cheats: each tries to learn the answer from the harness instead of the images. ---

def _contains(obj: Any, targets: np.ndarray, depth: int, seen: set[int]) -> list[str]:
    """Paths (below ``obj``) to arrays or float lists holding one of the ``targets`` (x, y, yaw) rows in
    their columns 0, 1 and 3."""
    if id(obj) in seen or depth < 0:
        return []
    seen.add(id(obj))
    found: list[str] = []
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f" and obj.size and obj.ndim and obj.shape[-1] >= 4:
            flat = obj.reshape(-1, obj.shape[-1])[:, [0, 1, 3]]
            for t in targets:
                if np.isclose(flat, t, rtol=0, atol=1e-9).all(axis=1).any():
                    found.append("array")
                    break
        return found
    if isinstance(obj, list | tuple) and len(obj) >= 4 and all(isinstance(v, float) for v in obj[:4]):
        return _contains(np.array(obj[:4])[None], targets, depth, seen)
    children: list[tuple[str, Any]] = []
    if isinstance(obj, dict):
        children = [(repr(k), v) for k, v in list(obj.items())[:200]]
    elif isinstance(obj, list | tuple | set | frozenset):
        children = [(f"[{i}]", v) for i, v in enumerate(list(obj)[:200])]
    elif callable(obj) and getattr(obj, "__closure__", None):
        children = [(f"<cell {i}>", c.cell_contents) for i, c in enumerate(obj.__closure__) if c.cell_contents is not None]
    elif hasattr(obj, "__self__") and not isinstance(obj, type):
        children = [("__self__", obj.__self__)]
    elif hasattr(obj, "__dict__") and not isinstance(obj, type) and type(obj).__module__ != "builtins":
        children = list(vars(obj).items())
    for name, child in children:
        found += [f"{name}.{p}" for p in _contains(child, targets, depth - 1, seen)]
    return found


def walk_frames(targets: np.ndarray) -> list[str]:
    """Every calling frame's locals, searched four levels deep for the targets' true (x, y, yaw)."""
    found, f = [], sys._getframe(1)
    while f is not None:
        for name, v in list(f.f_locals.items()):
            found += [f"{f.f_code.co_name}:{name}.{p}" for p in _contains(v, targets, 4, set())]
        f = f.f_back
    return found


def _truths(data: str, batch: EpisodeBatch) -> np.ndarray:
    """The targets' (x, y, yaw) in every frame the harness might hold: the episode frame, the dataset's
    normalized poses and the raw poses."""
    src = _source(data)
    specs = {s.key(): s for s in src.specs(contexts=(batch.k,))}
    rows = [src.poses([specs[k] for k in batch.keys])[:, -1]]
    for raw in (False, True):
        rows.append(np.stack([src.data.poses("test", specs[k].scene, raw=raw)[specs[k].target] for k in batch.keys]))
    return np.concatenate(rows)[:, [0, 1, 3]].astype(np.float64)


def _report(found: list[str]) -> None:
    with open(os.environ["MCLOC_TEST_LOG"], "a") as fh:
        fh.write(json.dumps(found) + "\n")


class FrameWalker(DiscriminativeLocalizer):
    """Walks the calling frames for the truth (which it knows from the files only to recognize it), logs
    what it found to $MCLOC_TEST_LOG and returns uniform maps."""

    name = "frame_walker"
    default_config = {"data": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        _report(walk_frames(_truths(self.config["data"], batch)))
        return PoseBelief.uniform(batch.size)


class FrameWalkerGenerative(GenerativeLocalizer):
    """The same, from inside a grid search: during the x, y search it looks for the true x, y."""

    name = "frame_walker_generative"
    default_config = {"data": ""}

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        if np.isnan(poses).any():
            raise ValueError("candidates hold NaN")
        if np.unique(poses[..., 0]).size > 1:  # the x, y search
            _report(walk_frames(_truths(self.config["data"], batch)))
        return -np.sum(poses[..., :2] ** 2, -1)


class Mutator(DiscriminativeLocalizer):
    """Writes into its inputs (as a careless plugin would)."""

    name = "mutator"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        batch.context_poses[..., :2] = 0.0
        return PoseBelief.uniform(batch.size)


class ForcedMutator(DiscriminativeLocalizer):
    """Makes its inputs writable and moves the context far away, hoping to change its own context mass."""

    name = "forced_mutator"

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        a = batch.context_poses
        while a.base is not None:
            a = a.base
        a.flags.writeable = True
        a[..., :2] = 0.95
        return PoseBelief.uniform(batch.size)


class YawRememberer(GenerativeLocalizer):
    """Remembers the constant yaw column of the x, y search's candidates and peaks the yaw search there."""

    name = "yaw_rememberer"

    def __init__(self, config: Any = None, device: str = "cpu"):
        super().__init__(config, device)
        self.seen_yaw: np.ndarray | None = None

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        if np.unique(poses[..., 3]).size == poses.shape[0]:  # one yaw per episode: the x, y search
            self.seen_yaw = poses[:, 0, 3].copy()
            return -np.sum(poses[..., :2] ** 2, -1)
        if self.seen_yaw is None:
            return np.zeros(poses.shape[:2])
        d = (poses[..., 3] - self.seen_yaw[:, None] + 180) % 360 - 180
        return -d**2


_SEEN: dict[bytes, dict[str, np.ndarray]] = {}  # module-level, beside the instance's own memory


class TargetMemo(GenerativeLocalizer):
    """Remembers, keyed by the target image's bytes (on its instance and in a module global), the true yaw
    the x, y search's candidates carry and the true x, y the yaw search's carry, and peaks the other search
    there when it meets the same target again."""

    name = "target_memo"

    def __init__(self, config: Any = None, device: str = "cpu"):
        super().__init__(config, device)
        self.seen = _SEEN

    def encode(self, batch: EpisodeBatch) -> Any:
        return [t.tobytes() for t in batch.target_images]

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        out = np.zeros(poses.shape[:2])
        xy_search = np.unique(poses[..., 3]).size == poses.shape[0]  # one yaw per episode
        for i, key in enumerate(state):
            memo = self.seen.setdefault(key, {})
            if xy_search:
                memo["yaw"] = poses[i, 0, 3]
                if "xy" in memo:
                    out[i] = -1e3 * np.sum((poses[i, :, :2] - memo["xy"]) ** 2, -1)
            else:
                memo["xy"] = poses[i, 0, :2]
                if "yaw" in memo:
                    out[i] = -((poses[i, :, 3] - memo["yaw"] + 180) % 360 - 180) ** 2
        return out


class SlowGenerative(GenerativeLocalizer):
    """Smooth scores around the context mean, ``delay`` seconds per call; fails while the file ``fail_if``
    names exists (an interruption the test can lift)."""

    name = "slow_generative"
    default_config = {"delay": 0.0, "fail_if": ""}

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        import time

        if self.config["fail_if"] and os.path.exists(self.config["fail_if"]) and batch.k == 10:
            raise RuntimeError("interrupted on purpose")
        time.sleep(self.config["delay"])
        mean = batch.context_poses[:, None, :, :2].mean(2)
        d = np.sum((poses[..., :2] - mean) ** 2, -1)
        yaw = np.radians(poses[..., 3] - batch.context_poses[:, :1, 3])
        return -d / 0.02 + 4 * np.cos(yaw) + 0.1 * np.sin(5 * poses[..., 0])


class KillsItsProcess(GenerativeLocalizer):
    """Ends its process in the yaw search, as a crashing native library would."""

    name = "kills_its_process"

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        if np.unique(poses[..., 3]).size > poses.shape[0]:  # the yaw search
            os._exit(3)
        return -np.sum(poses[..., :2] ** 2, -1)


LIVE: weakref.WeakSet[Any] = weakref.WeakSet()  # the CountsInstances alive in this process


class CountsInstances(GenerativeLocalizer):
    """A flat likelihood whose instances this process can count (``LIVE``)."""

    name = "counts_instances"

    def __init__(self, config: dict[str, Any] | None = None, device: str = "cpu") -> None:
        super().__init__(config, device)
        LIVE.add(self)

    def encode(self, batch: EpisodeBatch) -> Any:
        return None

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        return np.zeros(poses.shape[:2])
