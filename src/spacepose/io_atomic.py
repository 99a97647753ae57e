"""Transactional output folders: a result is all old or all new, never a mix.

``with staged_dir(target) as tmp:`` writes into a fresh folder beside `target`
(``.<name>.partial-<id>``) and, only when the block finishes without an exception, swaps it in:
the old folder is renamed aside, the new one renamed to `target`, the old one deleted. SIGINT
and SIGTERM are held during the two renames, so an interrupt lands either before the swap (the
previous result untouched, the partial folder removed) or after it. An exception or Ctrl-C in the
block removes the partial folder and leaves `target` as it was.

``replace_files(staging, target)`` does the same for a set of files that must join a folder
holding other data (a campaign's report next to its per-run files): each file is renamed in
with the signals held, so the report files change together.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

__all__ = [
    "InterruptedAfterCommit",
    "held_signals",
    "recover",
    "replace_files",
    "staged_dir",
    "staged_files",
    "staging_dir_for",
]


#: folders swapped in by staged_dir in this process, in order (the CLI says which were complete
#: when it is interrupted)
COMMITTED: list[Path] = []


class InterruptedAfterCommit(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) arrived while a complete result was being swapped in: the swap was
    finished, so the new result is in place; the command still stops."""


@contextlib.contextmanager
def held_signals() -> Iterator[None]:
    """Defer SIGINT/SIGTERM until the block is done (main thread only; else a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list = []
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, lambda s, f: got.append(s))
        except (ValueError, OSError):  # pragma: no cover - not settable here
            pass
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        for sig in got[:1]:
            if sig == signal.SIGINT or signal.getsignal(sig) is not signal.SIG_DFL:
                raise InterruptedAfterCommit
            os.kill(os.getpid(), sig)


def staging_dir_for(target: Path, tag: str = "partial") -> Path:
    target = Path(target)
    return target.parent / f".{target.name}.{tag}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def recover(target) -> None:
    """Tidy what a killed process (SIGKILL, power loss) left beside `target`: a previous result
    renamed aside but not yet replaced is put back; partial folders of dead processes are
    removed. Folders of live processes are left alone."""
    target = Path(target)
    if not target.parent.is_dir():
        return
    for p in sorted(target.parent.glob(f".{target.name}.*-*-*")):
        tag, _, rest = p.name[len(target.name) + 2 :].partition("-")
        pid = rest.split("-")[0]
        if tag not in ("partial", "old") or not pid.isdigit() or _alive(int(pid)):
            continue
        if tag == "old" and not target.exists():
            p.rename(target)
        else:
            shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def staged_dir(target) -> Iterator[Path]:
    """Yield a new empty folder beside `target`; swap it in as `target` on success."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    recover(target)
    tmp = staging_dir_for(target)
    tmp.mkdir()
    try:
        yield tmp
        with held_signals():
            old = None
            if target.exists():
                old = staging_dir_for(target, "old")
                target.rename(old)
            try:
                tmp.rename(target)
            except BaseException:
                if old is not None:
                    old.rename(target)
                raise
            COMMITTED.append(target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replace_files(staging: Path, target: Path) -> None:
    """Move every regular file of `staging` (recursively, symbolic links skipped) into
    `target`, signals held, then remove `staging`."""
    staging, target = Path(staging), Path(target)
    files = []
    for root, dirs, names in os.walk(staging, followlinks=False):
        dirs[:] = [d for d in dirs if not os.path.islink(os.path.join(root, d))]
        files += [Path(root, n) for n in names if not os.path.islink(os.path.join(root, n))]
    with held_signals():
        for src in sorted(files):
            dst = target / src.relative_to(staging)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    shutil.rmtree(staging, ignore_errors=True)


@contextlib.contextmanager
def staged_files(target, links: tuple[str, ...] = ("runs",)) -> Iterator[Path]:
    """Yield a staging folder inside `target` for files that join it (a campaign report next
    to its run files, which `links` make readable from the staging folder); on success the
    files replace their old versions together (`replace_files`), on failure they vanish."""
    target = Path(target)
    target.mkdir(parents=True, exist_ok=True)
    for stale in target.glob(".report.partial-*-*"):  # left by a killed process
        pid = stale.name.split("-")[1]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = target / f".report.partial-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    tmp.mkdir()
    try:
        for name in links:
            if (target / name).exists():
                (tmp / name).symlink_to(Path("..") / name)
        yield tmp
        for name in links:
            if (tmp / name).is_symlink():
                (tmp / name).unlink()
        replace_files(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
