"""`woa_jax.checkpoint.atomic_write_bytes`: the one atomic write (library and run store)."""

import errno
import os
import stat

import pytest

from woa_jax import checkpoint
from woa_jax.checkpoint import atomic_write_bytes


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_writes_replaces_and_leaves_a_readable_file(tmp_path):
    path = tmp_path / "sub" / "f.bin"  # missing parents are made
    atomic_write_bytes(path, b"old")
    atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert _leftovers(path.parent) == []


def test_file_and_folder_are_fsynced(tmp_path, monkeypatch):
    kinds = []
    real = os.fsync

    def fsync(fd):
        kinds.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    atomic_write_bytes(tmp_path / "f.bin", b"x")
    assert kinds == ["file", "dir"]  # the data before the rename, the rename after it


@pytest.mark.parametrize("where", ["write", "fsync", "replace", "interrupt"])
def test_a_failure_mid_write_leaves_the_old_file_intact(tmp_path, monkeypatch, where):
    path = tmp_path / "f.bin"
    atomic_write_bytes(path, b"old contents")

    def full_disk(*_):
        raise OSError(errno.ENOSPC, "No space left on device")

    def interrupt(*_):
        raise KeyboardInterrupt

    if where == "write":  # the disk fills while the data is written
        monkeypatch.setattr(os, "fdopen", _failing_fdopen(os.fdopen))
    elif where == "fsync":
        monkeypatch.setattr(os, "fsync", full_disk)
    elif where == "replace":
        monkeypatch.setattr(os, "replace", full_disk)
    else:  # Ctrl-C between the write and the rename
        monkeypatch.setattr(os, "replace", interrupt)
    with pytest.raises(KeyboardInterrupt if where == "interrupt" else OSError):
        atomic_write_bytes(path, b"new contents, longer than the old")
    assert path.read_bytes() == b"old contents"
    assert _leftovers(tmp_path) == []  # the temp file is removed


def _failing_fdopen(real):
    """os.fdopen whose file raises ENOSPC after writing half the data."""

    def fdopen(fd, mode):
        f = real(fd, mode)
        write = f.write

        class Half:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def write(self, data):
                write(data[: len(data) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")

            def __getattr__(self, name):
                return getattr(f, name)

        return Half() if "w" in mode else f

    return fdopen


def test_the_run_store_uses_the_library_write():
    from woa_jax.experiment import runstore

    assert runstore.atomic_write_bytes is checkpoint.atomic_write_bytes
