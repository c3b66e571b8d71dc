"""Atomic file replacement: write a temporary file beside the target, fsync it, rename it over the
target, fsync the directory. A process killed at any point leaves either the old file or the new one,
never a torn file; what it can leave is a hidden `.NAME.tmp<pid>` file, which readers ignore and
`clean_stale_temps` removes once its writer is gone."""
from __future__ import annotations

from contextlib import contextmanager
import os
from pathlib import Path
import re

_TMP = re.compile(r"^\..+\.tmp(\d+)$")


def temp_name(final: Path) -> Path:
    return final.with_name(f".{final.name}.tmp{os.getpid()}")


def fsync_path(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    try:
        os.fsync(fd)
    except OSError:          # some file systems refuse fsync on directories
        if not directory:
            raise
    finally:
        os.close(fd)


@contextmanager
def atomic_path(final: str | Path, fsync: bool = True):
    """`with atomic_path(p) as tmp: write tmp` -> p appears complete or not at all."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(final)
    try:
        yield tmp
        if fsync:
            fsync_path(tmp)
        os.replace(tmp, final)
        if fsync:
            fsync_path(final.parent, directory=True)
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(final: str | Path, text: str, fsync: bool = True) -> None:
    with atomic_path(final, fsync) as tmp:
        with open(tmp, "w") as fh:
            fh.write(text)


def clean_stale_temps(directory: str | Path) -> list[Path]:
    """Remove temporary files left by writers that no longer run; returns what was removed."""
    removed = []
    d = Path(directory)
    if not d.is_dir():
        return removed
    for p in d.iterdir():
        m = _TMP.match(p.name)
        if not m:
            continue
        pid = int(m.group(1))
        alive = True                 # our own (a writer of this process may be busy with it)
        if pid != os.getpid():
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                alive = False
            except PermissionError:
                pass
        if not alive:
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed
