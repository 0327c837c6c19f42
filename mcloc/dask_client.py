"""A client of the Dask scheduler a user named with ``--scheduler``: shared by ``mcloc-gen`` and ``mcloc-bench``.

A scheduler that cannot be reached is the caller's error, in one line. A scheduler with no workers yet (a batch
system still queueing them) is waited on, as Dask does, but said once on stderr: the run would otherwise sit at
0 with no word of why."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

BACKENDS = ("local", "dask")  # where mcloc-gen and mcloc-bench run their work: this machine, or a Dask cluster

SCHEDULER_TIMEOUT_S = 10  # the client retries a refused port until then


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def check_scheduler_address(scheduler: str, err: type[Exception]) -> None:
    """Refuse with ``err`` an address that no Dask scheduler can have: no port, an unknown scheme (``http://`` is
    the dashboard's), unbalanced IPv6 brackets. Called before any work."""
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import backends

    try:
        scheme, loc = parse_address(scheduler, strict=False)
        if scheme not in backends:
            hint = " (8787 is usually the dashboard; the scheduler listens on 8786)" if scheme.startswith("http") else ""
            known = ", ".join(s + "://" for s in sorted(backends))
            raise ValueError(f"unknown scheme {scheme}://; Dask's are {known}{hint}")
        if scheme != "inproc":
            parse_host_port(loc)
    except ValueError as e:
        raise err(f"--scheduler {scheduler!r} is not a Dask scheduler address like tcp://host:8786 ({e})") from None


def connect_scheduler(scheduler: str, err: type[Exception], tool: str,
                      notice: Callable[[str], None] = _stderr) -> Any:
    """A ``distributed.Client`` of ``scheduler`` once it has at least one worker; ``err`` (one line naming the
    address) when it cannot be reached; ``notice`` hears once that ``tool`` waits for a first worker."""
    from distributed import Client

    check_scheduler_address(scheduler, err)
    try:
        client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as e:
        raise err(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({e})") from None
    try:
        if not client.scheduler_info().get("workers"):
            notice(f"{tool}: the Dask scheduler at {scheduler} has no workers yet; waiting for one to join "
                   "(Ctrl-C stops)")
            client.wait_for_workers(1)
    except BaseException:
        client.close()
        raise
    return client
