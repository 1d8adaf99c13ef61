"""The output folder as one unit: a bake's files appear together or not at all.

Everything is written into a staging folder ``OUT.tmp-<random>`` beside ``OUT`` (same parent, so
the same file system), each file fsynced (:mod:`ies_bake.atomic`), then the staging folder is
fsynced and swapped in:

1. OUT absent: ``rename(staging, OUT)``.
2. OUT present, Linux: ``renameat2(staging, OUT, RENAME_EXCHANGE)`` swaps the two names in one
   atomic step; the previous set now sits under the staging name and is removed.
3. OUT present, elsewhere (or a file system without RENAME_EXCHANGE): ``rename(OUT,
   OUT.old-<random>)``, ``rename(staging, OUT)``, remove the old one.

The parent folder is fsynced after each rename. Crash windows (an interrupt, kill -9 or power cut
at any point):

- while writing, or before the swap: OUT is the previous complete set, untouched; the staging
  folder is left over.
- after the swap, before the old set is removed: OUT is the new complete set; the old set is left
  over (as ``OUT.tmp-...`` after an exchange, ``OUT.old-...`` after case 3).
- case 3 only, between its two renames: OUT is absent for that instant; the previous set is
  ``OUT.old-...`` and the new complete set ``OUT.tmp-...``. :func:`recover` (run before every
  write, and callable by readers) moves the new set into place (its marker says ``complete``),
  else the old one back.

So OUT is never a mixture. Leftovers are cleaned on the next write to OUT: only folders named
``OUT.tmp-*`` / ``OUT.old-*`` that hold the marker file :data:`MARKER` (ies_bake made them) and
that no live run holds locked (an ``flock`` on the marker while writing) are removed.

Every set carries the marker, so an existing OUT is only ever replaced if it is an ies_bake output
folder (marker present) or empty; any other folder is refused with a :class:`BakeError` rather
than deleted, and ``-o`` naming a file is refused in plain words.

Test hook: ``IES_BAKE_TEST_HOOK="<point>=exit"`` ends the process with ``os._exit(70)`` at the
named point, ``"<point>=sleep:<seconds>"`` sleeps there (so a test can kill it). Points:
``staged``, ``written-<n>`` (after the n-th file), ``complete``, ``aside`` (case 3),
``swapped``, ``done``.
"""
from __future__ import annotations

import ctypes
import json
import os
from pathlib import Path
import shutil
import sys
import time

from .. import __version__, atomic
from ..errors import BakeError

MARKER = ".ies_bake-output"
HOOK_ENV = "IES_BAKE_TEST_HOOK"
_RENAME_EXCHANGE = 2           # linux/fs.h


def checkpoint(point: str) -> None:
    """The test hook (module docstring); does nothing unless ``$IES_BAKE_TEST_HOOK`` names ``point``."""
    spec = os.environ.get(HOOK_ENV)
    if not spec:
        return
    name, _, action = spec.partition("=")
    if name != point:
        return
    if action == "exit":
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(70)
    if action.startswith("sleep:"):
        time.sleep(float(action[6:]))


def check_target(out) -> Path:
    """``out`` as an absolute path (symlinks resolved), or a :class:`BakeError` if it cannot be an
    output folder: a file, or an existing folder with other people's files in it."""
    out = Path(os.path.realpath(os.fspath(out)))
    if out.exists() and not out.is_dir():
        raise BakeError(out, None, "is a file, not a folder; -o names the output folder, e.g. -o baked")
    if out.is_dir() and not (out / MARKER).is_file() and any(out.iterdir()):
        raise BakeError(out, None, "is a folder that ies_bake did not write (no .ies_bake-output marker) "
                                   "and is not empty; outputs replace the whole folder, so name a new or "
                                   "empty one")
    if out.parent == out:
        raise BakeError(out, None, "cannot be a file system root; name a folder inside it")
    return out


def exchange(a: Path, b: Path) -> bool:
    """Atomically swap the names ``a`` and ``b`` (Linux renameat2); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), ctypes.c_uint(_RENAME_EXCHANGE))
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):    # EINVAL, ENOSYS, EOPNOTSUPP: the kernel or file system cannot exchange
        return False
    raise OSError(err, os.strerror(err), os.fspath(a), None, os.fspath(b))


def _marker_state(folder: Path) -> str | None:
    try:
        return json.loads((folder / MARKER).read_text()).get("state")
    except (OSError, ValueError, AttributeError):
        return None


def _locked(folder: Path) -> bool:
    """True while a live run holds the folder's marker locked (it is still writing it)."""
    try:
        import fcntl
    except ImportError:         # no flock (Windows): never treat a leftover as live
        return False
    try:
        fd = os.open(folder / MARKER, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def _siblings(out: Path) -> list[Path]:
    """Leftover staging / old folders of ``out`` that ies_bake made and no live run holds."""
    found = []
    try:
        entries = list(out.parent.iterdir())
    except OSError:
        return []
    for p in entries:
        if (p.name.startswith(out.name + ".tmp-") or p.name.startswith(out.name + ".old-")) \
                and p.is_dir() and not p.is_symlink() and (p / MARKER).is_file() and not _locked(p):
            found.append(p)
    return sorted(found)


def recover(out) -> None:
    """Bring ``out`` to a complete set if a crash left it absent (case 3 of the module docstring)
    and remove the leftovers of earlier runs."""
    out = Path(os.path.realpath(os.fspath(out)))
    left = _siblings(out)
    if not out.exists():
        new = [p for p in left if p.name.startswith(out.name + ".tmp-") and _marker_state(p) == "complete"]
        old = [p for p in left if p.name.startswith(out.name + ".old-")]
        pick = (new or old or [None])[0]
        if pick is not None:
            os.rename(pick, out)
            atomic.fsync_path(out.parent, directory=True)
            left.remove(pick)
    for p in left:
        shutil.rmtree(p, ignore_errors=True)


class OutputFolder:
    """``with OutputFolder(out) as f:`` write files under ``f.path``; a clean exit swaps them in as
    ``out`` (module docstring), an exception removes them and leaves ``out`` as it was."""

    def __init__(self, out):
        self.out = check_target(out)
        self.path: Path | None = None
        self.files = 0
        self._lock_fd: int | None = None

    def __enter__(self) -> "OutputFolder":
        recover(self.out)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        while True:
            staging = self.out.parent / f"{self.out.name}.tmp-{os.urandom(4).hex()}"
            try:
                staging.mkdir()
                break
            except FileExistsError:
                continue
        self.path = staging
        # the marker stays open and flock-ed for the whole run, so another run's clean-up sees
        # this folder as live; its state is rewritten in place (same inode, same lock)
        self._lock_fd = os.open(staging / MARKER, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            import fcntl

            fcntl.flock(self._lock_fd, fcntl.LOCK_EX)
        except ImportError:
            pass
        self._write_marker("writing")
        checkpoint("staged")
        return self

    def _write_marker(self, state: str) -> None:
        data = json.dumps({"tool": "ies_bake", "version": __version__, "state": state}).encode() + b"\n"
        os.ftruncate(self._lock_fd, 0)
        os.lseek(self._lock_fd, 0, os.SEEK_SET)
        os.write(self._lock_fd, data)
        os.fsync(self._lock_fd)

    def wrote(self, n: int = 1) -> None:
        """Count ``n`` finished files (for the test hook's ``written-<n>`` points)."""
        for _ in range(n):
            self.files += 1
            checkpoint(f"written-{self.files}")

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                try:
                    self._commit()
                except OSError as e:
                    # the swap failed with OUT as it was (an immutable folder, a full disk): the
                    # staged set goes, and the error names OUT, not the staging folder
                    aside = any(p.name.startswith(self.out.name + ".old-") for p in _siblings(self.out))
                    if os.path.lexists(self.path) and (os.path.lexists(self.out) or not aside):
                        shutil.rmtree(self.path, ignore_errors=True)
                    raise OSError(e.errno, e.strerror or str(e), str(self.out)) from None
            else:
                shutil.rmtree(self.path, ignore_errors=True)
        finally:
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None

    def _commit(self) -> None:
        staging, out, parent = self.path, self.out, self.out.parent
        self._write_marker("complete")        # recover() may only promote a complete set
        for root, _dirs, _files in os.walk(staging):
            atomic.fsync_path(root, directory=True)
        checkpoint("complete")
        check_target(out)          # nobody put a foreign folder there meanwhile
        if not os.path.lexists(out):
            os.rename(staging, out)
            atomic.fsync_path(parent, directory=True)
            checkpoint("swapped")
            old = None
        elif exchange(staging, out):
            atomic.fsync_path(parent, directory=True)
            checkpoint("swapped")
            old = staging
        else:
            old = parent / f"{out.name}.old-{os.urandom(4).hex()}"
            os.rename(out, old)
            atomic.fsync_path(parent, directory=True)
            checkpoint("aside")
            try:
                os.rename(staging, out)
            except OSError:
                os.rename(old, out)          # the previous set back in place
                raise
            atomic.fsync_path(parent, directory=True)
            checkpoint("swapped")
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        checkpoint("done")
