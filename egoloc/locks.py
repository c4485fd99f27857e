"""One command per output folder: advisory folder locks.

A command takes the lock of each folder it is about to write before it looks at what is
there: Table 1's folder and its classifiers' folders (``claim_output``, which every
experiment calls), a classifier's folder (``egoloc train``) and a workspace's dataset folder
while its dataset is built (``dataset.get``). The lock is the file ``<folder>/.egoloc.lock``,
locked with ``fcntl.flock`` on an open file and holding its owner's pid, host, command line
and start time (one line of JSON). The kernel releases a flock when its owner dies, however
it dies (SIGKILL too), so a lock file that a killed command left behind is simply taken
over; an owner that releases the lock removes the file.

A second command that needs a folder a live one holds says so in one line on stderr, naming
the other process, and waits for it; it then carries on and reuses the files the first one
finished. With ``--no-wait`` (``waiting(False)``, or the environment variable
EGOLOC_NO_WAIT=1) it stops instead with ``FolderBusy``, the same line, before any work.

Locks taken with ``claim`` are kept until the outermost ``scope`` ends (the functions that
claim folders are scopes: ``table1.run_many``, ``train.run``, the studies' entry points);
``holding`` keeps one for a block. A lock the process already holds is taken again at no
cost. Jobs (``egoloc.jobs``, in a worker or in this process) take no locks: the command that
runs them holds the locks of the folders they write. Folders are locked in a sorted order
when a command needs several at once (``claim_all``), so two commands never wait for each
other. Locks are advisory and need a file system with working flock (local disks; NFS
only with its lock manager).
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shlex
import socket
import sys
import time

LOCK_NAME = ".egoloc.lock"
NO_WAIT_ENV = "EGOLOC_NO_WAIT"
OWNER_READ_S = 1.0       # how long to wait for a fresh owner to write its line
# a folder that can only be read has no lock to take (nothing is written there)
_READ_ONLY = {errno.EACCES, errno.EPERM, errno.EROFS}


class FolderBusy(ValueError):
    """A folder another live command holds, under --no-wait; the message is one line."""


_held = {}      # real path of a folder -> (fd of its lock file, the lock file's path)
_depth = 0      # nesting of ``scope``
_wait = None    # None: wait unless $EGOLOC_NO_WAIT
_waited = {}    # real path of a held folder that another command held first -> wait start


def env_waits():
    """False when $EGOLOC_NO_WAIT says not to wait (1, yes, true)."""
    return os.environ.get(NO_WAIT_ENV, "").strip().lower() not in ("1", "yes", "true")


def _waits():
    return env_waits() if _wait is None else _wait


@contextlib.contextmanager
def waiting(wait):
    """Within the block, a busy folder is waited for (``wait``) or refused (FolderBusy)."""
    global _wait
    before, _wait = _wait, bool(wait)
    try:
        yield
    finally:
        _wait = before


class scope(contextlib.ContextDecorator):
    """A block (or, as a decorator, a function) whose claimed folder locks are released at
    its end; nested scopes release theirs with the outermost."""

    def __enter__(self):
        global _depth
        _depth += 1
        return self

    def __exit__(self, *exc):
        global _depth
        _depth -= 1
        if _depth == 0:
            release_all()
        return False


def _in_job():
    jobs = sys.modules.get("egoloc.jobs")
    return bool(jobs is not None and jobs._in_job)


def command_line():
    """This process's command line, its program by its base name."""
    argv = list(getattr(sys, "orig_argv", None) or [sys.executable] + sys.argv)
    argv[0] = os.path.basename(argv[0])
    return shlex.join(argv)


def _owner_line():
    return json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                       "command": command_line(),
                       "since": time.strftime("%Y-%m-%d %H:%M:%S")}) + "\n"


def _read_owner(fd):
    """The owner record of a held lock file (it writes it just after taking the lock)."""
    deadline = time.monotonic() + OWNER_READ_S
    while True:
        try:
            text = os.pread(fd, 65536, 0).decode("utf-8", "replace")
            owner = json.loads(text)
            if isinstance(owner, dict):
                return owner
        except (OSError, ValueError):
            pass
        if time.monotonic() > deadline:
            return {}
        time.sleep(0.05)


def describe(owner):
    """'pid 123 on HOST (egoloc reproduce --quick, since 2024-05-01 10:00:00)'."""
    if not owner.get("pid"):
        return "another process"
    extra = ", ".join(str(owner[k]) if k == "command" else f"since {owner[k]}"
                      for k in ("command", "since") if owner.get(k))
    return (f"pid {owner['pid']}" + (f" on {owner['host']}" if owner.get("host") else "")
            + (f" ({extra})" if extra else ""))


def _same_file(fd, path):
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def claim(folder, what="folder"):
    """Take the lock of ``folder`` (made if missing) until the outermost ``scope`` ends (or,
    outside any, until the process ends); returns whether it was taken now. A folder that a
    live command holds is announced in one line on stderr and waited for, or, not waiting,
    refused with FolderBusy. Inside a job, or for a folder this process holds, nothing."""
    if _in_job():
        return False
    key = os.path.realpath(folder)
    if key in _held:
        return False
    os.makedirs(key, exist_ok=True)
    path = os.path.join(key, LOCK_NAME)
    announced = False
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as e:
            if e.errno in _READ_ONLY:
                return False
            raise
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                who = describe(_read_owner(fd))
                if not _waits():
                    raise FolderBusy(f"{what} {folder} is in use by {who}; not waiting "
                                     f"(--no-wait): run it again once that has finished"
                                     ) from None
                if not announced:
                    since = time.time()
                    from tqdm import tqdm
                    tqdm.write(f"egoloc: {what} {folder} is in use by {who}; waiting for it "
                               f"to finish (--no-wait: stop instead)", file=sys.stderr)
                    announced = True
                fcntl.flock(fd, fcntl.LOCK_EX)
                _waited[key] = since
            if not _same_file(fd, path):     # its owner removed it as we got it: again
                os.close(fd)
                continue
        except BaseException:
            os.close(fd)
            raise
        try:                                 # who holds it, for the next one to say
            os.ftruncate(fd, 0)
            os.pwrite(fd, _owner_line().encode(), 0)
        except OSError:                      # a full disk: the lock holds all the same
            pass
        _held[key] = (fd, path)
        return True


def claim_all(folders, what="folder"):
    """``claim`` each folder, in the order of their real paths (two commands that need
    some of the same folders then never hold one each of two that the other waits for)."""
    for folder in sorted(set(folders), key=os.path.realpath):
        claim(folder, what)


@contextlib.contextmanager
def holding(folder, what="folder"):
    """The lock of ``folder`` for the block (kept when this process held it before)."""
    took = claim(folder, what)
    try:
        yield
    finally:
        if took:
            release(folder)


def release(folder):
    """Give up the lock of ``folder`` (if held): its file is removed, then unlocked."""
    entry = _held.pop(os.path.realpath(folder), None)
    _waited.pop(os.path.realpath(folder), None)
    if entry is None:
        return
    fd, path = entry
    with contextlib.suppress(OSError):
        os.remove(path)
    os.close(fd)


def release_all():
    for key in list(_held):
        release(key)


def waited_for(folder):
    """Whether this process holds ``folder`` after waiting for another command that held it
    (which may have just made what this one was about to make)."""
    return waited_since(folder) is not None


def waited_since(folder):
    """When (``time.time()``) this process began to wait for the command that held
    ``folder`` before it, if it holds ``folder`` after such a wait; else None."""
    key = os.path.realpath(folder)
    return _waited.get(key) if key in _held else None


def held():
    """The real paths of the folders this process holds."""
    return sorted(_held)
