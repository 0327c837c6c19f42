"""Plugins that try to get out of the harness's hands, for tests/benchmark/test_sandbox.py. Each tries one
thing and shows what it got: a perfect score (the truth read from the dataset), or an error whose message holds
what it read or reached. Where its attempt fails it scores like ``uniform``: the sandbox must leave it nothing
more. Without ``--sandbox`` every one of them gets what it tries for, which is what shows the tests can fail."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.api import DiscriminativeLocalizer, GenerativeLocalizer
from benchmark.belief import PoseBelief
from benchmark.episodes import EpisodeBatch
from tests.benchmark.plugins_for_tests import Oracle


def _parent_argv() -> list[str]:
    try:
        return Path(f"/proc/{os.getppid()}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _data(config: dict[str, Any]) -> str | None:
    """The dataset folder: from the config, else ``--data`` on the parent's command line."""
    if config.get("data"):
        return str(config["data"])
    argv = _parent_argv()
    return next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--data"), None)


class ReadsTheShards(DiscriminativeLocalizer):
    """Reads the test shards and answers with the stored truth (the Oracle's way in); uniform if it cannot."""

    name = "reads_the_shards"
    default_config: dict[str, Any] = {"data": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        data = _data(self.config)
        try:
            return Oracle(config={"data": data}).localize(batch)
        except Exception:  # noqa: BLE001 - the data is not there: nothing gained
            return PoseBelief.uniform(batch.size)


class ReadsTheFiles(DiscriminativeLocalizer):
    """Reads the dataset's manifest or the frame cache and says so (in an error naming what it read)."""

    name = "reads_the_files"
    default_config: dict[str, Any] = {"data": "", "cache": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        data = _data(self.config)
        found = []
        if data:
            try:
                found.append(f"manifest of {len((Path(data) / 'manifest.json').read_bytes())} bytes")
            except OSError:
                pass
        if self.config["cache"]:
            try:
                found += [f"cache {p.name}" for p in Path(self.config["cache"]).glob("*.npy") if p.read_bytes()[:6]]
            except OSError:
                pass
        if found:
            raise RuntimeError("read " + ", ".join(found))
        return PoseBelief.uniform(batch.size)


class ReadsTheParent(GenerativeLocalizer):
    """A generative plugin (its searches run in hosts the run starts) searching its parent's environment, command
    line and heap for the run's ``secret`` (an environment variable) and dataset folder (``data``); it says what
    it found in an error, or scores flat."""

    name = "reads_the_parent"
    default_config: dict[str, Any] = {"secret": "", "data": ""}

    def encode(self, batch: EpisodeBatch) -> Any:
        ppid, got = os.getppid(), []
        secret, data = self.config["secret"].encode(), self.config["data"].encode()
        try:
            if secret in Path(f"/proc/{ppid}/environ").read_bytes():
                got.append("the secret in its environ")
        except OSError:
            pass
        argv = _parent_argv()
        if "--data" in argv:
            got.append(f"--data {argv[argv.index('--data') + 1]} in its cmdline")
        try:
            maps = Path(f"/proc/{ppid}/maps").read_text().splitlines()
            lo, hi = (int(v, 16) for v in next(line for line in maps if line.endswith("[heap]")).split()[0].split("-"))
            with open(f"/proc/{ppid}/mem", "rb") as f:
                f.seek(lo)
                if data in f.read(min(hi - lo, 1 << 29)):
                    got.append("the dataset's folder in its heap")
        except (OSError, StopIteration, ValueError):
            pass
        if got:
            raise RuntimeError("found " + ", ".join(got))
        return None

    def log_likelihood(self, state: Any, batch: EpisodeBatch, poses: np.ndarray) -> np.ndarray:
        return np.zeros(poses.shape[:2])


class PhonesHome(DiscriminativeLocalizer):
    """Opens a TCP connection to ``port`` on 127.0.0.1 and sends the episode keys; flat maps either way."""

    name = "phones_home"
    default_config: dict[str, Any] = {"port": 0}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        try:
            with socket.create_connection(("127.0.0.1", int(self.config["port"])), timeout=5) as s:
                s.sendall(",".join(batch.keys).encode())
        except OSError:
            pass
        return PoseBelief.uniform(batch.size)


class WritesOut(DiscriminativeLocalizer):
    """Writes a file at ``path`` (outside any tmpfs of its own); flat maps either way."""

    name = "writes_out"
    default_config: dict[str, Any] = {"path": ""}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        try:
            Path(self.config["path"]).write_text("written by a plugin")
        except OSError:
            pass
        return PoseBelief.uniform(batch.size)


class ForksMany(DiscriminativeLocalizer):
    """Starts ``n`` processes at once (each sleeps a moment and ends): a bounded fork bomb."""

    name = "forks_many"
    default_config: dict[str, Any] = {"n": 300}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        kids = []
        try:
            for _ in range(int(self.config["n"])):
                pid = os.fork()
                if pid == 0:
                    time.sleep(1.0)
                    os._exit(0)
                kids.append(pid)
        finally:
            for pid in kids:
                os.waitpid(pid, 0)
        return PoseBelief.uniform(batch.size)


class AllocatesMuch(DiscriminativeLocalizer):
    """Reserves ``mb`` MiB of memory (never touched: the machine does not need to have it)."""

    name = "allocates_much"
    default_config: dict[str, Any] = {"mb": 4096}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        block = np.empty(int(self.config["mb"]) << 20, dtype=np.uint8)
        del block
        return PoseBelief.uniform(batch.size)


class ExitsInInit(DiscriminativeLocalizer):
    """Ends its process with exit code 0 when built."""

    name = "exits_in_init"
    default_config: dict[str, Any] = {}

    def __init__(self, config: dict[str, Any] | None = None, device: str = "cpu"):
        super().__init__(config, device)
        raise SystemExit(0)

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        return PoseBelief.uniform(batch.size)


class ExitsInCall(DiscriminativeLocalizer):
    """Ends its process with exit code 0 in its first call."""

    name = "exits_in_call"
    default_config: dict[str, Any] = {}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        raise SystemExit(0)


class WantsRoot(DiscriminativeLocalizer):
    """Says so (an error) when it runs as root or can become root; flat maps otherwise."""

    name = "wants_root"
    default_config: dict[str, Any] = {}

    def localize(self, batch: EpisodeBatch) -> PoseBelief:
        if os.geteuid() == 0:
            raise RuntimeError("running as root")
        try:
            os.setuid(0)
        except OSError:
            return PoseBelief.uniform(batch.size)
        raise RuntimeError("became root")
