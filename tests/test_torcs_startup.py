"""Real TORCS: start-up failures name their cause (a corrupted robot .so, a taken port), and
``install`` repairs a corrupted robot instead of saying "already installed"."""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import pytest

from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge import batch_env, install, paths
from torcs_bridge.client import ScrClient, TorcsDied
from torcs_bridge.launcher import RaceConfig, TorcsError, TorcsProcess, lease_fixed_port

pytestmark = torcs_marks(180)


def _copy_install(dst: Path) -> None:
    """The installed cache (headers, builds, LIBDIR, record) copied under dst, re-pointed."""
    src, stamp = paths.cache_dir(), paths.read_stamp()
    for name in ("include", "libdir"):
        shutil.copytree(src / name, dst / name, symlinks=True)
    build, native = Path(stamp["build"]), Path(stamp["native_lib"])
    shutil.copytree(build, dst / "build" / build.name)
    shutil.copytree(native.parent, dst / "native" / native.parent.name)
    stamp.update(build=str(dst / "build" / build.name), libdir=str(dst / "libdir"),
                 native_lib=str(dst / "native" / native.parent.name / native.name))
    (dst / "install.json").write_text(json.dumps(stamp))


def _first_message_error(proc: TorcsProcess) -> str:
    cli = ScrClient(proc.port, alive=proc.alive, timeout_s=20, why=proc.failure_report)
    try:
        with pytest.raises(TorcsDied) as err:
            cli.identify(timeout_s=20)
        return str(err.value)
    finally:
        cli.close()
        proc.close()


def test_corrupt_robot_is_named_and_reinstalled(tmp_path, monkeypatch):
    _copy_install(tmp_path)
    monkeypatch.setenv(paths.CACHE_ENV, str(tmp_path))
    assert paths.installed()
    so = paths.robot_so()
    so.write_bytes(b"not an ELF file " * 256)  # same path, other bytes
    with pytest.raises(RuntimeError, match="not the verified build"):
        batch_env.check_installed()
    msg = _first_message_error(TorcsProcess(RaceConfig(track="aalborg")))
    assert "could not load the robot" in msg and "No driver for that race" in msg, msg
    assert "invalid ELF header" in msg, msg
    record = install.install()
    assert paths.installed() and record["verify"]["steps"] == 200
    assert paths.file_sha256(so) == paths.file_sha256(Path(record["build"]) / so.name)


def test_taken_port_is_named():
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    port = other.getsockname()[1]
    try:
        with pytest.raises(TorcsError, match=f"127.0.0.1:{port} is taken by another program"):
            lease_fixed_port(port)
        msg = _first_message_error(TorcsProcess(RaceConfig(track="aalborg"), port=port))
        assert f"UDP port 127.0.0.1:{port} is taken by another program" in msg, msg
        assert "Address already in use" in msg, msg
    finally:
        other.close()
