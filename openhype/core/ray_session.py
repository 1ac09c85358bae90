"""A Ray session for the commands that spread work over CPUs or machines (`sweep`, `preprocess`).

Convention: `ray_session(address, workers)` checks and connects before any work (Ray missing, an address
nobody answers at, a cluster that refuses the client: `InputError`) and yields `(ray, cpus)`: the module and
the CPUs its tasks may use. Without an address it starts a local Ray of `workers` CPUs (default: this
machine's), with this package's folder on its workers' PYTHONPATH, and shuts it down on leaving; with one
(`HOST:PORT`, `ray://HOST:PORT` or `auto`) it joins that cluster, whose workers must import the same
openhype and read the same paths (a shared file system), and a cluster with token authentication needs
RAY_AUTH_MODE=token (and its token) here. A Ray already running in this process (`ray.init` by the caller)
is used as it is. `finished(ray, refs, what)` yields the tasks' results as they finish, a task's
`InputError` raised here as one of its own kind (an `OutOfMemoryError` stays one), and cancels what is left
when its caller stops.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from openhype.core.errors import InputError

EXECUTORS = ("local", "ray")  # where a command's tasks run: this process, or Ray
OBJECT_STORE_BYTES = 200 * 1024 * 1024  # a local Ray's object store: results pass through it one at a time


def check_reachable(address: str) -> None:
    """A HOST:PORT (or ray://HOST:PORT) address must accept a connection; 'auto' is left to Ray."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray-address {address}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=3).close()
    except OSError as error:
        raise InputError(f"--ray-address {address}: unreachable ({error.strerror or error})") from None


@contextlib.contextmanager
def _absolute_pythonpath() -> Iterator[None]:
    """PYTHONPATH with this package's folder first and every entry absolute while Ray starts, so the
    workers it starts (they inherit it) import the same openhype from any working directory."""
    import openhype

    before = os.environ.get("PYTHONPATH")
    entries = [str(Path(openhype.__file__).resolve().parents[1])]
    entries += [str(Path(entry).resolve()) for entry in (before or "").split(os.pathsep) if entry]
    os.environ["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(entries))
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = before


def check_workers(workers: int | None) -> None:
    """`InputError` for a `--workers` count below 1 (None: this machine's CPUs); the callers check it before
    any work, `ray_session` again."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers: must be at least 1, got {workers}")


@contextlib.contextmanager
def ray_session(address: str | None = None, workers: int | None = None) -> Iterator[tuple[Any, int]]:
    """(ray, cpus) of a local Ray or a cluster (module docstring)."""
    check_workers(workers)
    workers = workers or os.cpu_count() or 1
    try:
        import ray
    except ImportError:
        raise InputError("--executor ray: Ray is not installed (pip install 'openhype[ray]')") from None
    if ray.is_initialized():
        yield ray, int(ray.cluster_resources().get("CPU", workers))
        return
    if address is not None:
        check_reachable(address)
    options = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    try:
        if address is None:
            with _absolute_pythonpath():
                ray.init(num_cpus=workers, object_store_memory=OBJECT_STORE_BYTES, **options)
        else:
            ray.init(address=address, **options)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as error:
        # a cluster started with token authentication (Ray's default) refuses a client without its token
        hint = "; a cluster with token authentication needs RAY_AUTH_MODE=token here (and its token)" \
            if address is not None and "RAY_AUTH_MODE" not in os.environ else ""
        raise InputError(f"--ray-address {address or '(local)'}: Ray did not start or connect "
                         f"({' '.join(str(error).split())[:200]}){hint}") from None
    try:
        yield ray, workers if address is None else int(ray.cluster_resources().get("CPU", 1))
    finally:
        ray.shutdown()


def finished(ray: Any, refs: list[Any], what: Callable[[Any], str]) -> Iterator[tuple[Any, Any]]:
    """(ref, result) of each task of `refs` as it finishes. A task that raised `InputError` raises it here; any
    other failure (its exception, a worker lost) is a RuntimeError naming `what(ref)`. When the caller stops
    early (a failure, an interrupt) the tasks not finished are cancelled: nothing else starts."""
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                result = ray.get(done[0])
            except ray.exceptions.RayError as error:
                cause = getattr(error, "cause", None)
                if isinstance(cause, InputError):  # its own kind (an out-of-memory refusal keeps its exit code)
                    raise type(cause)(str(cause)) from None
                raise RuntimeError(f"{what(done[0])} failed on Ray:\n{error}") from None
            yield done[0], result
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
