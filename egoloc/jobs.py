"""Independent jobs: one way to run them, in this process, on local worker processes, or on a
Dask cluster, with their results returned in the order of the jobs.

A job is a module-level function and a tuple of arguments that describe it completely: all of
its randomness comes from that description (seed streams keyed by workspace, cell and
episode index), never from which worker runs it or when, so every backend gives the same
results. Backends:

- ``local`` (default): ``jobs`` spawned worker processes (spawn, since OpenMP is not fork-safe
  once torch is loaded); default ``jobs`` = the machine's core count; ``jobs=1`` runs in this
  process (for debugging);
- ``dask``: ``scheduler`` (``tcp://HOST:PORT``, or the environment variable
  ``EGOLOC_SCHEDULER`` when neither is given) names a running Dask scheduler; the same jobs
  are submitted to it.

Threads: every job runs torch, BLAS and the OpenMP pools of other libraries (scikit-learn's)
on one thread (so sums are added in one order, results do not depend on the number of jobs,
and two jobs never oversubscribe the cores) and Numba on cores // jobs threads locally, one
on Dask (whose workers run as many tasks at once as they have threads); Numba's parallel
kernels give the same results on any number of threads. With no more jobs than cores, jobs x
threads never exceed the cores. A worker that dies fails the run with a message naming the
unfinished jobs; a run's results are written only after all of its jobs have returned, and
every file (a job's too: a classifier, a planner) is written atomically, so nothing is
half-written, also when Ctrl-C stops the workers. A command killed outright (SIGKILL, or
SIGTERM to it alone) takes its local workers with it (Linux: the kernel's parent-death
signal), so none goes on running its jobs.
"""
from __future__ import annotations

import os
import re
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from tqdm import tqdm

SCHEDULER_ENV = "EGOLOC_SCHEDULER"
MAX_JOBS = 256
KILL_WAIT_S = 5.0   # how long a stopped worker may take to clean up before SIGKILL
PR_SET_PDEATHSIG = 1   # linux/prctl.h


def cores():
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                       # not on Linux
        return os.cpu_count() or 1


THREADS_ENV = "EGOLOC_THREADS"


def limit_threads():
    """What every egoloc process a user or a vectorised env starts does first: torch, BLAS
    (OpenBLAS) and OpenMP get ``EGOLOC_THREADS`` threads each (default 1), not one per core.
    egoloc's matrices are small, so extra threads only spin against those of the other
    processes sharing the cores (docs/soak.md measures it); a fixed count also makes the
    floating point independent of the machine's core count. Numba keeps its pool (only the
    batch renderer is parallel; job workers set it with ``set_threads``). Returns the count."""
    import torch
    from threadpoolctl import threadpool_limits
    raw = os.environ.get(THREADS_ENV, "1")
    try:
        n = int(raw)
        if n < 1:
            raise ValueError
    except ValueError:
        raise ValueError(f"{THREADS_ENV} must be a whole number >= 1, got {raw!r}") from None
    torch.set_num_threads(n)
    threadpool_limits(n)                 # kept until changed: no context manager
    return n


def set_threads(numba_threads):
    """One torch thread, ``numba_threads`` Numba threads (at most its pool's size)."""
    import torch
    from numba import config as numba_config, set_num_threads
    torch.set_num_threads(1)
    set_num_threads(max(1, min(numba_threads, numba_config.NUMBA_NUM_THREADS)))


# glibc's mallopt parameters (malloc.h) and the sizes the heap is given back under Dask
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
HEAP_MMAP_BYTES = 32 << 20    # glibc's largest mmap threshold: smaller blocks come from the heap
HEAP_TRIM_BYTES = 64 << 20    # free heap top kept before it is returned to the system


def heap_for_kernels():
    """Undo what a Dask nanny's MALLOC_TRIM_THRESHOLD_ does to a worker's glibc malloc:
    setting it also fixes the mmap threshold at 128 KiB, so every large temporary array of a
    kernel (a view's run tables, about 2 MB) is mapped, faulted in page by page and unmapped
    again at each call (measured in docs/design/speed-dask.md). Sets both thresholds back to
    heap sizes, once per process; nothing happens where the variable is not set (local
    workers) or where the C library has no mallopt. Returns whether it set them."""
    global _heap_set
    if _heap_set or "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return False
    import ctypes
    import ctypes.util
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    _heap_set = bool(mallopt(M_MMAP_THRESHOLD, HEAP_MMAP_BYTES)
                     and mallopt(M_TRIM_THRESHOLD, HEAP_TRIM_BYTES))
    return _heap_set


_heap_set = False


class _Stopped(BaseException):
    """Raised in a local worker's job by the parent's SIGTERM, so that the job's atomic
    writes remove their temporary files before the worker exits."""


_in_job = _stopping = False


def _on_sigterm(signum, frame):
    global _stopping
    if _in_job and not _stopping:
        _stopping = True
        raise _Stopped
    os._exit(128 + signum)


def _worker_signals():
    """Local workers leave Ctrl-C to the parent, which stops them with SIGTERM (no tracebacks
    of theirs, no temporary files left), and get that SIGTERM too when the parent dies
    without stopping them (killed): no orphan goes on running its jobs."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    _terminate_with_parent(signal.SIGTERM)


def _terminate_with_parent(signum):
    """Linux: have the kernel send ``signum`` to this process when its parent dies
    (prctl PR_SET_PDEATHSIG); elsewhere nothing. A parent already gone: exit now."""
    import ctypes
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0)
    except (OSError, AttributeError):          # no prctl here
        return
    if os.getppid() != parent:                 # died before prctl took effect
        os._exit(128 + signum)


def _call(fn, args, numba_threads):
    """A job as a worker runs it: threads set, then fn(*args); returns (its result, its wall
    seconds, the CPU seconds of the process meanwhile, all threads)."""
    global _in_job
    import time
    from threadpoolctl import threadpool_limits
    set_threads(numba_threads)
    heap_for_kernels()                     # under a Dask nanny
    _in_job = True
    try:
        with threadpool_limits(1):         # BLAS and OpenMP; Numba's own threads are kept
            wall, cpu = time.perf_counter(), time.process_time()
            result = fn(*args)
            return result, time.perf_counter() - wall, time.process_time() - cpu
    except BaseException:
        if _stopping:          # _Stopped, or what a Numba callback made of it: the job's
            os._exit(143)      # atomic writes have cleaned up on the way here
        raise
    finally:
        _in_job = False


class JobError(RuntimeError):
    """A job that could not finish because its worker died; the message names the job."""


def _died(who, lost, jobs, name):
    """JobError's message: which jobs a dead worker left unfinished (a local pool cannot tell
    which of the jobs in flight killed it)."""
    shown = ", ".join(f"{i} {name(jobs[i])}".rstrip() for i in lost[:3])
    more = f" and {len(lost) - 3} more" if len(lost) > 3 else ""
    return (f"{who} died; unfinished job{'s' if len(lost) != 1 else ''}: {shown}{more}. "
            "Runs with unfinished jobs were not written; files that finished jobs wrote "
            "are kept")


class Runner:
    """Runs lists of jobs on one backend (see the module); ``map`` keeps their order. Local
    workers are started at the first ``map`` and kept for the next ones until ``close`` (or
    the end of the ``with`` block, or of the program). After a ``map``, ``seconds`` holds
    each job's (wall, CPU) seconds as its worker measured them, in the order of the jobs."""

    def __init__(self, jobs=None, scheduler=None):
        self._pool = None
        self.seconds = []
        if jobs is not None and scheduler:
            raise ValueError("--jobs and --scheduler exclude each other: the jobs run either "
                             "on local workers or on the Dask cluster")
        if jobs is None and not scheduler:
            scheduler = os.environ.get(SCHEDULER_ENV) or None
        if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int)
                                 or not 1 <= jobs <= MAX_JOBS):
            raise ValueError(f"--jobs must be an integer in 1..{MAX_JOBS}, got {jobs!r}")
        if scheduler and not re.fullmatch(r"[a-z]+://[^\s/]+", scheduler):
            raise ValueError(f"a Dask scheduler address is PROTOCOL://HOST:PORT, e.g. "
                             f"tcp://10.0.0.5:8786 (--scheduler or ${SCHEDULER_ENV}), "
                             f"got {scheduler!r}")
        self.scheduler = scheduler
        self.jobs = cores() if jobs is None else jobs
        if self.scheduler:
            try:
                import distributed  # noqa: F401
            except ImportError:
                raise ValueError("a Dask scheduler needs Dask's distributed engine: "
                                 "pip install 'egoloc[dask]'") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self, kill=False):
        """Stop the local worker processes, if any were started (``kill``: now, without
        waiting for the jobs they run: SIGTERM, so that their atomic writes clean up, then
        SIGKILL for a worker still alive after KILL_WAIT_S)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            # taken now: shutdown() forgets the pool's manager thread
            manager = getattr(pool, "_executor_manager_thread", None)
            if kill:
                processes = list((getattr(pool, "_processes", None) or {}).values())
                for process in processes:
                    process.terminate()
                for process in processes:
                    process.join(KILL_WAIT_S)
                    if process.is_alive():
                        process.kill()
            pool.shutdown(wait=not kill, cancel_futures=True)
            if kill and manager is not None:
                # let the manager thread finish (it closes its wakeup pipe) and drop it from
                # the exit hook's list: that hook writes to the pipe without the pool's lock,
                # and a close racing with it printed a traceback after Ctrl-C
                from concurrent.futures import process as pool_module
                try:
                    manager.join(KILL_WAIT_S)
                finally:
                    pool_module._threads_wakeups.pop(manager, None)

    def __repr__(self):
        return (f"Runner(dask {self.scheduler})" if self.scheduler else
                f"Runner(local, {self.jobs} job{'s' if self.jobs > 1 else ''})")

    @property
    def in_process(self):
        return not self.scheduler and self.jobs == 1

    def map(self, fn, jobs, desc=None, name=None, progress=True, size=None, unit="job",
            done=None):
        """[fn(*job) for job in jobs], run on the backend; ``name(job)`` names a job in errors
        (beside its index), ``size(job)`` is what it adds to the progress bar (in ``unit``s;
        default 1); ``done(index, result)`` is called here as each job's result arrives (an
        exception it raises stops the map like a job's own: local workers are stopped, Dask
        jobs cancelled)."""
        jobs = [tuple(j) for j in jobs]
        name = name or (lambda job: "")
        sizes = [size(j) if size else 1 for j in jobs]
        bar = tqdm(total=sum(sizes), desc=desc, unit=unit, disable=not progress or not jobs)
        self.seconds = [None] * len(jobs)

        def arrived(i, timed):
            result, *self.seconds[i] = timed
            bar.update(sizes[i])
            if done is not None:
                done(i, result)
        try:
            if self.scheduler:
                out = self._dask(fn, jobs, name, arrived)
            elif self.jobs == 1 or len(jobs) <= 1:
                out = self._here(fn, jobs, arrived)
            else:
                out = self._local(fn, jobs, name, arrived)
            return [timed[0] for timed in out]
        finally:
            bar.close()

    def _here(self, fn, jobs, arrived):
        import torch
        before = torch.get_num_threads()
        try:
            out = []
            for i, job in enumerate(jobs):
                out.append(_call(fn, job, cores()))
                arrived(i, out[-1])
            return out
        finally:
            torch.set_num_threads(before)

    def _local(self, fn, jobs, name, arrived):
        import multiprocessing as mp
        import weakref
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.jobs, mp_context=mp.get_context("spawn"),
                                             initializer=_worker_signals)
            weakref.finalize(self, self._pool.shutdown, cancel_futures=True)
        threads = max(1, cores() // self.jobs)
        futures = {self._pool.submit(_call, fn, job, threads): i for i, job in enumerate(jobs)}
        out = [None] * len(jobs)
        try:
            for f in as_completed(futures):
                out[futures[f]] = f.result()
                arrived(futures[f], out[futures[f]])
        except BrokenProcessPool:
            lost = sorted(i for f, i in futures.items() if not f.done() or f.exception())
            self.close(kill=True)               # a broken pool takes no more jobs
            raise JobError(_died("a worker process", lost, jobs, name)) from None
        except BaseException:                   # Ctrl-C, or a job's own error
            self.close(kill=True)
            raise
        return out

    def _dask(self, fn, jobs, name, arrived):
        from distributed import Client, KilledWorker, as_completed as dask_completed
        try:
            client = Client(self.scheduler, timeout="20s")
        except (OSError, TimeoutError) as e:
            raise ValueError(f"cannot reach the Dask scheduler at {self.scheduler} (--scheduler "
                             f"or ${SCHEDULER_ENV}): {e}") from None
        with client:
            futures = [client.submit(_call, fn, job, 1, pure=False) for job in jobs]
            index = {f.key: i for i, f in enumerate(futures)}
            out = [None] * len(jobs)
            try:
                for f in dask_completed(futures):
                    out[index[f.key]] = f.result()
                    arrived(index[f.key], out[index[f.key]])
            except KilledWorker as e:
                task = getattr(e, "task", None)
                lost = ([index[task]] if task in index else
                        sorted(index[f.key] for f in futures if f.status != "finished"))
                raise JobError(_died("a Dask worker", lost, jobs, name)) from None
            finally:
                client.cancel([f for f in futures if not f.done()])
        return out
