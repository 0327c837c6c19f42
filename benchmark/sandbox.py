"""Sandboxed plugin hosts (``mcloc-bench run --sandbox``): every process that runs a submitted plugin's code runs
under bubblewrap, with nothing of the machine but what scoring needs.

A sandboxed host gets new user, pid, network, IPC and UTS namespaces: it sees no other process (its ``/proc``
is its own), no network (not even the machine's loopback), and runs as ``nobody`` with no capabilities. Its file
system is read-only binds of the system's libraries (``/usr``), the Python installation and environment, the
project's own package folders (never a checkout's root, which may hold ``data/`` and ``results/``), the
plugin's package or file and its checkpoint; ``/tmp`` is a private tmpfs, ``/dev`` a minimal one (the GPU's
device nodes only with ``--device cuda``). It dies with its parent. Its environment is rebuilt from nothing.
Limits: address space (``--sandbox-memory``), processes and threads (``--sandbox-processes``: a cgroup's
``pids.max`` where the machine lets one be made, else ``RLIMIT_NPROC``) and open files (``--sandbox-files``).

The batches reach a host over its two pipes, as without the sandbox; the truth never does (the searches get
their conditioning alone), and the dataset, its frame cache and the results folder are not in its file system.
A sandbox that cannot start (no bubblewrap, namespaces refused, no way to limit processes) is an error, never a
run without one.
"""

from __future__ import annotations

import glob
import importlib.util
import os
import resource
import shutil
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcloc.errors import McLocError

from .registry import file_target, registered

PROJECT_PACKAGES = ("mcloc", "benchmark", "baselines", "walker", "worldgen")
"""The project's own top-level packages: a host imports the harness's side of them (and a built-in plugin its
``baselines``); each is bound by its own folder."""
NOBODY = 65534
CGROUP_ROOTS = (Path("/sys/fs/cgroup/pids"), Path("/sys/fs/cgroup"))  # cgroup v1's pids hierarchy, then v2's


class SandboxError(McLocError):
    """The sandbox cannot start here; the message says why (the CLI exits with code 2)."""


@dataclass(frozen=True)
class Sandbox:
    """The limits of each sandboxed host: ``memory_mb`` of address space, ``processes`` (threads included) and
    ``open_files``. The defaults fit the bundled models' hosts (a ``gen_att`` search host peaks near 1.1 GB
    resident and 4 GB of address space, with a thread per core)."""

    memory_mb: int = 16384
    processes: int = 256
    open_files: int = 1024

    def problem(self) -> str | None:
        """What is wrong with the limits, as the CLI's options name them (None: nothing)."""
        for flag, v, lo in (("--sandbox-memory", self.memory_mb, 64), ("--sandbox-processes", self.processes, 8),
                            ("--sandbox-files", self.open_files, 32)):
            if not lo <= v <= 2**40:
                return f"{flag} must be at least {lo}, got {v}"
        return None

    def record(self) -> dict[str, Any]:
        """What a run's header records of the sandbox."""
        return {"tool": f"bubblewrap {_bwrap_version()}", "memory_mb": self.memory_mb, "processes": self.processes,
                "open_files": self.open_files}


def _bwrap() -> str:
    path = shutil.which("bwrap")
    if path is None:
        raise SandboxError("--sandbox needs bubblewrap (the bwrap command; Debian's bubblewrap package, which "
                           "scripts/install.sh installs), and it is not on PATH")
    return path


def _bwrap_version() -> str:
    out = subprocess.run([_bwrap(), "--version"], capture_output=True, text=True).stdout.split()
    return out[-1] if out else "unknown"


def _top_level(spec: str) -> str:
    """The top-level module of a registered name's or ``module:Class`` spec, found without importing it."""
    targets = registered().get(spec)
    module = (targets[0] if targets else spec).rpartition(":")[0] or spec
    return module.split(".")[0]


def _package_folders(name: str) -> list[Path]:
    """Where the top-level module ``name`` lives: its package folders, or its single file."""
    try:
        found = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        found = None
    if found is None:
        return []
    if found.submodule_search_locations:
        return [Path(p) for p in found.submodule_search_locations]
    return [Path(found.origin)] if found.origin else []


def plugin_paths(model: str, checkpoint: str | None) -> list[Path]:
    """What a sandboxed host must read of the plugin: its package (or file) and its checkpoint file."""
    path = file_target(model)
    paths = [Path(path).resolve()] if path is not None else _package_folders(_top_level(model))
    if checkpoint is not None:
        paths.append(Path(checkpoint).resolve())
    return paths


def _system_binds() -> list[str]:
    """The read-only system: /usr with the host's layout of /lib, /lib64, /bin and /sbin (links or folders),
    the loader's cache, and the Python installation and environment."""
    args = ["--ro-bind", "/usr", "/usr"]
    for top in ("/lib", "/lib64", "/lib32", "/bin", "/sbin"):
        if os.path.islink(top):
            args += ["--symlink", os.readlink(top), top]
        elif os.path.isdir(top):
            args += ["--ro-bind", top, top]
    for f in ("/etc/ld.so.cache", "/etc/ld.so.conf", "/etc/localtime"):
        if os.path.exists(f):
            args += ["--ro-bind", f, f]
    envs = [sys.base_prefix, sys.prefix, os.path.dirname(os.path.realpath(sys.executable))]
    # site folders added beside the environment's own (a .pth's site.addsitedir, a user site); never a bare
    # folder of sys.path, which may be a checkout's root
    envs += [p for p in sys.path if os.path.basename(p) in ("site-packages", "dist-packages") and os.path.isdir(p)]
    for p in dict.fromkeys(envs):
        if not p.startswith("/usr/"):
            args += ["--ro-bind", p, p]
    return args


def _gpu_binds() -> list[str]:
    args: list[str] = []
    for node in sorted(glob.glob("/dev/nvidia*")) + sorted(glob.glob("/dev/dri/*")):
        args += ["--dev-bind", node, node]
    for p in ("/proc/driver/nvidia", "/sys"):
        if os.path.exists(p):
            args += ["--ro-bind", p, p]
    return args


def _cgroup(processes: int) -> Path | None:
    """A new cgroup whose ``pids.max`` is ``processes``, or None where none can be made here."""
    for root in CGROUP_ROOTS:
        if not (root / "cgroup.procs").exists():
            continue
        if root.name != "pids" and "pids" not in (root / "cgroup.subtree_control").read_text(errors="replace").split():
            continue  # cgroup v2 without the pids controller for children
        group = root / f"mcloc-sandbox-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        try:
            group.mkdir()
            (group / "pids.max").write_text(str(processes))
        except OSError:
            try:
                group.rmdir()
            except OSError:
                pass
            continue
        return group
    return None


def remove_cgroup(group: Path | None) -> None:
    """Remove a sandbox's cgroup once its processes are gone (they die with the sandbox's pid namespace)."""
    if group is None:
        return
    for _ in range(50):
        try:
            group.rmdir()
            return
        except FileNotFoundError:
            return
        except OSError:
            time.sleep(0.02)


@dataclass
class Launch:
    """A sandboxed command: its argv, environment and the function the child runs before bwrap (limits, the
    cgroup), and the cgroup to remove once it has ended."""

    argv: list[str]
    env: dict[str, str]
    preexec: Any
    cgroup: Path | None


def launch(box: Sandbox, command: list[str], read_only: list[Path], env: dict[str, str], device: str = "cpu"
           ) -> Launch:
    """How to run ``command`` in the sandbox ``box``, with ``read_only`` paths bound beside the system's and the
    project's, and ``env`` its whole environment (beside PATH, HOME and LANG)."""
    if (why := box.problem()) is not None:
        raise SandboxError(why)
    bwrap = _bwrap()
    binds = _system_binds()
    paths = [p for name in PROJECT_PACKAGES for p in _package_folders(name)] + list(read_only)
    for p in dict.fromkeys(str(Path(q)) for q in paths):
        if not os.path.exists(p):
            raise SandboxError(f"the sandbox cannot bind {p}: it does not exist")
        binds += ["--ro-bind", p, p]
    if device.startswith("cuda"):
        binds += _gpu_binds()
    argv = [bwrap, "--unshare-user", "--uid", str(NOBODY), "--gid", str(NOBODY), "--unshare-pid", "--unshare-net",
            "--unshare-ipc", "--unshare-uts", "--hostname", "mcloc-sandbox", "--die-with-parent", "--new-session",
            "--cap-drop", "ALL", "--proc", "/proc", "--dev", "/dev", "--tmpfs", "/tmp",
            *binds,  # after the tmpfs: a path bound under /tmp (a checkpoint there) stays visible over it
            "--chdir", "/tmp", "--", *command]
    group = _cgroup(box.processes)
    if group is None and os.geteuid() == 0:
        raise SandboxError("--sandbox cannot limit the plugin's processes here: running as root (where RLIMIT_NPROC "
                           "does not hold) and no cgroup with a pids controller can be made under /sys/fs/cgroup")
    limits = [(resource.RLIMIT_AS, box.memory_mb << 20), (resource.RLIMIT_NOFILE, box.open_files)]
    if group is None:
        limits.append((resource.RLIMIT_NPROC, box.processes))
    procs = str(group / "cgroup.procs") if group is not None else None

    def preexec() -> None:  # in the child, between fork and exec: bwrap and all it starts inherit these
        if procs is not None:
            with open(procs, "w") as f:
                f.write(str(os.getpid()))
        for what, value in limits:
            resource.setrlimit(what, (value, value))

    full_env = {"PATH": "/usr/bin:/bin", "HOME": "/tmp", "LANG": "C.UTF-8", **env}
    return Launch(argv, full_env, preexec, group)


def run_command(box: Sandbox, command: list[str], read_only: list[Path], env: dict[str, str], device: str = "cpu"
                ) -> int:
    """Run ``command`` in the sandbox, its output on this process's; its exit code."""
    go = launch(box, command, read_only, env, device)
    try:
        return subprocess.run(go.argv, env=go.env, preexec_fn=go.preexec, stdin=subprocess.DEVNULL).returncode
    finally:
        remove_cgroup(go.cgroup)


def check_available(box: Sandbox) -> None:
    """Start an empty sandbox once: a machine that cannot run one (no bubblewrap, user namespaces refused, no
    process limit) fails here, before the run does any work."""
    go = launch(box, [os.path.realpath(sys.executable), "-c", "pass"], [], {})
    try:
        r = subprocess.run(go.argv, env=go.env, preexec_fn=go.preexec, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        raise SandboxError(f"--sandbox: bubblewrap could not start ({e})") from None
    finally:
        remove_cgroup(go.cgroup)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or [f"exit code {r.returncode}"])[-1]
        raise SandboxError(f"--sandbox: bubblewrap cannot make a sandbox on this machine ({last})")
