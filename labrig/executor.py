"""The one place that chooses where heavy work runs: this machine as today, or a Dask cluster.

`--scheduler local` keeps each command's own behaviour (its process pool, or none); `local:N` starts a
`distributed.LocalCluster` of N worker processes on loopback; `tcp://host:8786` joins a running scheduler;
`--scheduler-file` joins one described by a file (`dask scheduler --scheduler-file`, dask-jobqueue). Every choice
yields a `concurrent.futures.Executor`, so the jobs never know which one they got. Dask is imported only when a
cluster is asked for.
Every local process pool is `spawn_pool`'s (re-exported here from `labrig.analysis.pools`, the lowest layer that
needs one: the model's reference sweeps build theirs with it too).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from labrig.analysis.pools import spawn_pool
from labrig.errors import ConfigError, LabrigError

if TYPE_CHECKING:  # Dask is imported only when a cluster is asked for
    from distributed import Client

SCHEDULER_HELP = ("where heavy work runs: local (this machine, as without a cluster), local:N (a Dask LocalCluster "
                  "of N worker processes), or tcp://HOST:8786 (a running Dask scheduler)")
SCHEDULER_FILE_HELP = "join the Dask scheduler described by this file (dask scheduler / dask-jobqueue write it)"
INSTALL_HINT = "install the cluster extra: pip install -e '.[cluster]'"
_LOCAL_N = re.compile(r"local:(\d+)")


class ClusterError(LabrigError):
    """A scheduler that cannot be reached or started, or Dask missing."""


@dataclass(frozen=True)
class Where:
    """A parsed `--scheduler` / `--scheduler-file`: kind is local, localcluster, address or file."""

    kind: str
    workers: int = 0
    address: str = ""

    @property
    def is_cluster(self) -> bool:
        return self.kind != "local"

    def describe(self) -> str:
        return {"local": "this machine", "localcluster": f"a LocalCluster of {self.workers} worker processes",
                "address": f"the Dask scheduler at {self.address}",
                "file": f"the Dask scheduler in {self.address}"}[self.kind]


def parse_scheduler(scheduler: str = "local", scheduler_file: Path | None = None) -> Where:
    """Check the options and say where the work goes; a bad value is a one-line ConfigError."""
    if scheduler_file is not None:
        if scheduler not in ("local", ""):
            raise ConfigError("--scheduler and --scheduler-file are both given", "give only one of them")
        if not Path(scheduler_file).is_file():
            raise ConfigError(f"--scheduler-file {scheduler_file} does not exist",
                              "start the scheduler first (dask scheduler --scheduler-file FILE) or fix the path")
        _refuse_untrusted_address(_file_address(Path(scheduler_file)), f"--scheduler-file {scheduler_file}")
        return Where("file", address=str(scheduler_file))
    text = scheduler.strip()
    if text == "local":
        return Where("local")
    match = _LOCAL_N.fullmatch(text)
    if match:
        workers = int(match.group(1))
        if workers < 1:
            raise ConfigError(f"--scheduler {scheduler} has no workers", "use local:1 or more, e.g. local:2")
        return Where("localcluster", workers=workers)
    if re.fullmatch(r"(tcp|tls|ucx|inproc)://\S+", text):
        _refuse_untrusted_address(text, f"--scheduler {text}")
        return Where("address", address=text)
    raise ConfigError(f"--scheduler {scheduler!r} is not understood",
                      "use local, local:N (e.g. local:2) or tcp://HOST:8786")


#: Set to 1 to join an unencrypted (tcp://, ucx://) scheduler on another machine: see docs/cluster.md.
TRUST_ENV = "LABRIG_TRUST_SCHEDULER"


def _refuse_untrusted_address(address: str | None, given: str) -> None:
    """Dask pickles tasks and results: whoever runs the scheduler, or sits on an unencrypted link to it, runs code
    in labrig. A plain-text scheduler off this machine is refused unless the operator says the network is trusted."""
    if not address or os.environ.get(TRUST_ENV) == "1":
        return
    match = re.fullmatch(r"(tcp|ucx)://(\[[^\]]+\]|[^:/]+)(?::\d+)?/?", address.strip())
    if match is None:
        return  # tls:// (Dask's own TLS settings apply), inproc://, or a form Dask will reject itself
    host = match.group(2).strip("[]")
    if host == "localhost" or _is_loopback_ip(host):
        return
    raise ConfigError(f"{given}: {address} is an unencrypted, unauthenticated Dask connection to another machine, "
                      "and Dask unpickles what the scheduler sends (whoever runs it, or can reach the link, runs "
                      "code here)", f"use tls:// with Dask's TLS settings (docs/cluster.md), or set {TRUST_ENV}=1 if "
                      "the scheduler and the network are yours")


def _is_loopback_ip(host: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _file_address(path: Path) -> str | None:
    """The `address` a Dask scheduler file holds (None if it cannot be read: Dask then says why)."""
    import json

    try:
        with open(path, "rb") as handle:
            data = json.loads(handle.read(1 << 20))
    except (OSError, ValueError, RecursionError):
        return None
    address = data.get("address") if isinstance(data, dict) else None
    return address if isinstance(address, str) else None


def _import_distributed():  # noqa: ANN202
    try:
        import distributed
    except ImportError:
        raise ClusterError("Dask distributed is not installed", INSTALL_HINT) from None
    return distributed


#: Dask settings for a LocalCluster on this machine: its workers share the cores with the scheduler, so the
#: housekeeping that samples every few milliseconds (statistical profiler, GIL and system monitors) is slowed
#: down or off. Remote workers keep their own configuration.
QUIET_LOCAL_CLUSTER = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.gil.enabled": False,
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


@contextmanager
def local_cluster_client(workers: int) -> Iterator[Client]:
    """A Client of a LocalCluster of `workers` single-threaded worker processes on loopback, for the block."""
    distributed = _import_distributed()
    import dask

    with dask.config.set(QUIET_LOCAL_CLUSTER), \
            distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                     dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        yield client


@contextmanager
def _client(where: Where) -> Iterator[Client]:
    """A `distributed.Client` for a cluster choice; a LocalCluster lives exactly as long as the block."""
    distributed = _import_distributed()
    if where.kind == "localcluster":
        with local_cluster_client(where.workers) as client:
            yield client
        return
    try:
        client = (distributed.Client(scheduler_file=where.address, timeout="10s") if where.kind == "file"
                  else distributed.Client(where.address, timeout="10s"))
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"cannot reach {where.describe()} ({exc})",
                           "start it (dask scheduler; dask worker ADDRESS) or check the address") from None
    with client:
        yield client


@contextmanager
def open_executor(where: Where, local: Callable[[], Executor | None] = lambda: None) -> Iterator[Executor | None]:
    """The executor for `where`: `local()` (a command's own pool, or None: its default) or a Dask client's.

    Callers submit plain functions and arguments; workers read their inputs (videos) by path from shared storage.
    """
    if not where.is_cluster:
        pool = local()
        if pool is None:
            yield None
            return
        with pool:
            yield pool
        return
    with _client(where) as client:
        yield client.get_executor()


def local_pool(processes: int) -> Callable[[], Executor | None]:
    """A factory of a spawned process pool of `processes` (None below 2: work in this process)."""
    def make() -> Executor | None:
        return spawn_pool(processes) if processes >= 2 else None
    return make
