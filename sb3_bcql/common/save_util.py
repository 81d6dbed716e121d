"""Writing files so that no reader ever sees half of one and no interrupted write damages the old one.

One design for every file the package writes: the content goes to a temporary file beside the target
(``.<name>.<machine>.<pid>-<random>.tmp``), which is renamed over the target once complete (a rename within a
folder is atomic). :func:`atomic_write` does it for a file (model saves, result records, reports, benchmark
results); :func:`atomic_folder` for a folder built in place (the dataset builder's behaviour cache).
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import re
import shutil
import socket
import stat
import tempfile
import time
from collections.abc import Iterator
from typing import IO, Any


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for the ``with`` block, then rename it over ``path``.

    An exception (or a killed process) leaves ``path`` as it was. ``path`` gets the mode an ordinary write gives
    it (an existing file keeps its own; a new one ``0o666`` less the umask). A symbolic link writes the file it
    points to and stays a link, except a link of another user in a shared sticky folder, which is refused
    (:func:`check_link_owner`). Temporary files of killed writes are removed first
    (:func:`remove_stale_temporary_files`).

    :param mode: ``"wb"`` (binary) or ``"w"`` (text, UTF-8)
    """
    final = pathlib.Path(path)
    if final.parent.exists():
        check_link_owner(final.absolute())
    final = final.resolve()  # through symbolic links: replace the file a link points to, not the link
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporary_files(final)
    file_mode = stat.S_IMODE(final.stat().st_mode) if final.exists() else 0o666 & ~current_umask()
    fd, tmp_name = tempfile.mkstemp(prefix=temporary_prefix(final), suffix=".tmp", dir=final.parent)
    os.close(fd)
    try:
        with open(tmp_name, mode, encoding=None if "b" in mode else "utf-8") as file:
            yield file
        os.chmod(tmp_name, file_mode)
        os.replace(tmp_name, final)
    except BaseException:
        if os.path.exists(tmp_name):
            os.remove(tmp_name)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` with :func:`atomic_write`."""
    with atomic_write(path, "w") as file:
        file.write(text)


def write_json(path: str | os.PathLike, data: Any, indent: int | None = 1) -> None:
    """Write ``data`` as JSON to ``path`` with :func:`atomic_write`."""
    write_text(path, json.dumps(data, indent=indent))


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike) -> Iterator[pathlib.Path]:
    """A temporary folder beside ``path`` for the ``with`` block to fill, renamed to ``path`` when the block
    succeeds and removed when it raises, so that ``path`` is either absent or complete. ``path`` must not
    exist yet (a folder cannot be renamed over another)."""
    final = pathlib.Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporary_files(final)
    partial = pathlib.Path(tempfile.mkdtemp(prefix=temporary_prefix(final), suffix=".tmp", dir=final.parent))
    try:
        yield partial
        partial.rename(final)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise


def current_umask() -> int:
    """The process's umask (read by setting it and setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: a temporary file of another machine's save is removed only once it is this old (no save takes a day)
STALE_TEMPORARY_SECONDS = 24 * 3600


def machine_tag() -> str:
    """Names this machine's process-id space: the host name and, where Linux has one, the inode of the PID
    namespace (two containers may share a host name, not a namespace). Only ``[A-Za-z0-9_-]``."""
    try:
        namespace = str(os.stat("/proc/self/ns/pid").st_ino)
    except OSError:
        namespace = "0"
    host = re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname()) or "host"
    return f"{host}-{namespace}"


def temporary_prefix(final: pathlib.Path) -> str:
    """The start of the names of ``save()``'s temporary files for ``final``: ``.<name>.<machine>.<pid>-``."""
    return f".{final.name}.{machine_tag()}.{os.getpid()}-"


def remove_stale_temporary_files(final: pathlib.Path, now: float | None = None) -> list[pathlib.Path]:
    """Remove the temporary files that saves of ``final`` killed midway left (``save()`` names them
    ``.<name>.<machine>.<pid>-<random>.tmp``, :func:`temporary_prefix`): this machine's whose process no longer
    runs, and any that is older than :data:`STALE_TEMPORARY_SECONDS` (a save on another machine sharing the
    folder cannot be asked whether it runs). Saves running now keep theirs. Names are compared as text, so
    ``model[1].zip`` is handled like any other name."""
    now = time.time() if now is None else now
    start, tag = f".{final.name}.", machine_tag()
    removed: list[pathlib.Path] = []
    try:
        names = os.listdir(final.parent)
    except FileNotFoundError:
        return removed
    for name in names:
        if not (name.startswith(start) and name.endswith(".tmp")):
            continue
        candidate = final.parent / name
        machine, _, rest = name[len(start) : -len(".tmp")].rpartition(".")
        if "." in machine:
            continue  # a temporary file of another name that starts like this one (model.zip.1)
        pid_text = rest.split("-", 1)[0]
        ours_and_dead = machine == tag and pid_text.isdigit() and int(pid_text) != os.getpid()
        ours_and_dead = ours_and_dead and not _process_runs(int(pid_text))
        try:
            if ours_and_dead or now - candidate.lstat().st_mtime > STALE_TEMPORARY_SECONDS:
                if candidate.is_dir() and not candidate.is_symlink():
                    shutil.rmtree(candidate)  # an atomic_folder's
                else:
                    candidate.unlink()
                removed.append(candidate)
        except FileNotFoundError:
            pass
    return removed


def check_link_owner(path: pathlib.Path) -> None:
    """Refuse to follow ``path`` where Linux's ``protected_symlinks`` rule would: a symbolic link in a sticky,
    world-writable folder (``/tmp``, a shared results folder), owned neither by this user nor by the folder's
    owner. ``save()`` resolves links itself, so the kernel's rule would not apply without this.

    :raises PermissionError: such a link, with what to do
    """
    if not path.is_symlink():
        return
    folder = path.parent.stat()
    owner = path.lstat().st_uid
    sticky_shared = folder.st_mode & stat.S_ISVTX and folder.st_mode & stat.S_IWOTH
    if sticky_shared and owner not in (os.geteuid(), folder.st_uid):
        raise PermissionError(
            f"{path} is a symbolic link of another user (uid {owner}) in the shared sticky folder {path.parent}: "
            "it is not followed, as the kernel would not follow it for an ordinary write. Remove the link or "
            "save under another name."
        )


def _process_runs(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # it exists (another user's), or this system cannot tell: keep its file
    return True
