"""Campaign engine: one task per flight on a local process pool or as Ray tasks, results yielded as they finish.

    for key, outcome in engine.run(fn, jobs, engine="local" | "ray", workers=K):
        ...                                   # outcome: Done(value) | Raised(error) | Lost(error)

`jobs` maps a key to the argument tuple of `fn(*args)`; `fn` is a module-level function (it is pickled by
reference). Used by `python -m sim.campaign` and `python -m sim.bench` (`--engine local|ray --workers K`).

Two kinds of failure are told apart (docs/design/decisions/campaign-engine.md):
- **infrastructure**: the process running the task died (killed, out of memory, a segfault in a native library) or
  Ray lost the task with its node. The task is run again, at most RETRIES more times; only then is it `Lost`.
- **the task's own**: `fn` raised. It is never run again (the same inputs raise again: a retry would hide nothing
  and cost a flight); it comes back as `Raised`. A flight whose figures are bad returns normally: it is `Done`.

Ray: a local instance of `workers` CPUs, or with RAY_ADDRESS set (`ray start --head` on one node, `ray start
--address HEAD:6379` on the others) the running cluster, whose CPUs bound the flights in parallel.

The local pool keeps one single-worker `ProcessPoolExecutor` per slot with one task in flight each, so a broken pool
names exactly the task its dead worker held; the slot's pool is replaced and the other slots run on. Ray retries a
task on a worker or node failure by itself (`max_retries`, `retry_exceptions=False`).
"""
from __future__ import annotations

import dataclasses
import os
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

ENGINES = ("local", "ray")
RETRIES = 2          # re-runs of a task whose process died, before it is reported lost
RAY_HINT = "the ray engine needs Ray. Fix: pip install -e '.[ray]'"


@dataclasses.dataclass(frozen=True)
class Done:
    value: object
    attempts: int = 1


@dataclasses.dataclass(frozen=True)
class Raised:
    """`fn` raised: the task's own failure, not retried."""
    error: str
    traceback: tuple[str, ...] = ()
    attempts: int = 1


@dataclasses.dataclass(frozen=True)
class Lost:
    """The task's process died RETRIES + 1 times (infrastructure)."""
    error: str
    attempts: int = RETRIES + 1


def run(fn: Callable, jobs: dict, engine: str = "local", workers: int = 1, retries: int = RETRIES,
        on_retry: Callable | None = None) -> Iterator[tuple[object, Done | Raised | Lost]]:
    """Yield (key, outcome) for every job as it finishes. workers=1 with the local engine runs in this process
    (nothing to retry there: a dead process is this one)."""
    if engine == "ray":
        yield from _run_ray(fn, jobs, workers, retries)
    elif engine == "local":
        yield from (_run_inline(fn, jobs) if workers <= 1 else _run_pool(fn, jobs, workers, retries, on_retry))
    else:
        raise ValueError(f"engine {engine!r} is unknown: use one of {', '.join(ENGINES)}")


def _call(fn, args):
    """Run in the worker: a raise becomes a Raised outcome (picklable), so the parent never mistakes it for a
    dead process."""
    try:
        return Done(fn(*args))
    except Exception as exc:
        return Raised(_one_line(exc), tuple(traceback.format_exc().splitlines()[-3:]))


def _one_line(exc) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


def _run_inline(fn, jobs):
    for key, args in jobs.items():
        yield key, _call(fn, args)


def _run_pool(fn, jobs, workers, retries, on_retry):
    queue = list(jobs.items())[::-1]                # pop() takes the first job
    attempts = dict.fromkeys(jobs, 0)
    slots = [ProcessPoolExecutor(max_workers=1) for _ in range(min(workers, len(jobs)))]
    running = {}                                    # future -> (slot index, key)
    try:
        def submit(slot):
            key, args = queue.pop()
            attempts[key] += 1
            running[slots[slot].submit(_call, fn, args)] = (slot, key)

        for slot in range(len(slots)):
            if queue:
                submit(slot)
        while running:
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in done:
                slot, key = running.pop(future)
                try:
                    outcome = future.result()
                except BrokenProcessPool as exc:        # the slot's worker died holding this task
                    slots[slot].shutdown(wait=False, cancel_futures=True)
                    slots[slot] = ProcessPoolExecutor(max_workers=1)
                    if attempts[key] <= retries:
                        if on_retry is not None:
                            on_retry(key, attempts[key])
                        queue.append((key, jobs[key]))
                    else:
                        yield key, Lost(f"worker died: {exc}".splitlines()[0], attempts[key])
                    if queue:
                        submit(slot)
                    continue
                if queue:
                    submit(slot)
                yield key, dataclasses.replace(outcome, attempts=attempts[key])
    finally:
        for pool in slots:
            pool.shutdown(wait=False, cancel_futures=True)


def _run_ray(fn, jobs, workers, retries):
    try:
        import ray
    except ImportError:
        raise SystemExit(f"error: {RAY_HINT}") from None
    if not ray.is_initialized():
        env = {"env_vars": {k: os.environ[k] for k in ("PYTHONPATH", "MPLBACKEND", "JSBSIM_DEBUG") if k in os.environ}}
        if os.environ.get("RAY_ADDRESS"):       # a running cluster (`ray start` on each node): all its CPUs
            ray.init(address=os.environ["RAY_ADDRESS"], log_to_driver=False, runtime_env=env)
        else:                                   # a local instance of `workers` CPUs
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, runtime_env=env)
    task = ray.remote(max_retries=retries, retry_exceptions=False)(_call)
    pending = {task.remote(fn, args): key for key, args in jobs.items()}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            key = pending.pop(ref)
            try:
                yield key, ray.get(ref)
            except Exception as exc:                 # the worker or node died retries + 1 times
                yield key, Lost(f"ray task failed: {_one_line(exc)}", retries + 1)
