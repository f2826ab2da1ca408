"""Launcher and install pieces that need no TORCS run: race file, port leases, errors."""

from __future__ import annotations

import fcntl
import os
import xml.etree.ElementTree as ET

import pytest

from torcs_bridge import install, launcher, paths


def _attr(root: ET.Element, section_path: str, name: str) -> str:
    node = root
    for part in section_path.split("/"):
        node = next(s for s in node.findall("section") if s.get("name") == part)
    return next(a for a in node if a.get("name") == name).get("val")


@pytest.mark.skipif(not paths.track_categories(), reason="torcs-data tracks not installed")
def test_race_file_for_any_installed_track():
    tracks = paths.track_categories()
    assert tracks["aalborg"] == "road" and tracks["alpine-1"] == "road"
    oval = next(t for t, c in tracks.items() if c == "oval")
    cfg = launcher.RaceConfig(track=oval, fuel_factor=1.5, damage_factor=0.5, laps=3)
    root = ET.fromstring(launcher.race_xml(cfg).split("\n", 2)[2])  # after the DOCTYPE
    assert _attr(root, "Tracks/1", "name") == oval
    assert _attr(root, "Tracks/1", "category") == "oval"
    assert _attr(root, "Practice", "fuel consumption factor") == "1.5"
    assert _attr(root, "Practice", "damage factor") == "0.5"
    assert _attr(root, "Practice", "laps") == "3"
    assert _attr(root, "Drivers/1", "module") == paths.ROBOT_NAME
    default = ET.fromstring(launcher.race_xml(launcher.RaceConfig()).split("\n", 2)[2])
    assert _attr(default, "Practice", "fuel consumption factor") == "0.0"  # -nofuel
    assert _attr(default, "Practice", "damage factor") == "0.0"  # -nodamage


def test_race_config_errors_name_the_field():
    for kw, word in [({"fuel_factor": -1}, "fuel_factor"), ({"laps": 0}, "laps"),
                     ({"mode": "x"}, "mode")]:
        with pytest.raises(ValueError, match=word):
            launcher.RaceConfig(**kw)


def test_port_leases_never_collide(tmp_path, monkeypatch):
    monkeypatch.setenv(paths.LOCK_DIR_ENV, str(tmp_path))
    leases = [launcher.lease_port() for _ in range(20)]
    try:
        assert len({lz.port for lz in leases}) == 20
        # another process/run cannot take a leased port: its flock fails
        fd = os.open(tmp_path / f"port-{leases[0].port}.lock", os.O_RDWR)
        with pytest.raises(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        leases[0].release()
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free again once released
        os.close(fd)
    finally:
        for lz in leases:
            lz.release()


def test_install_step_errors_are_clear():
    with pytest.raises(install.InstallError, match="my step: .*failed"):
        install.run(["false"], "my step")
    with pytest.raises(install.InstallError, match="not found"):
        install.run(["/nonexistent/tool"], "other step")


def test_private_cache_dir_override(monkeypatch, tmp_path):
    monkeypatch.setenv(paths.CACHE_ENV, str(tmp_path / "c"))
    assert paths.cache_dir() == tmp_path / "c"
    assert paths.private_libdir() == tmp_path / "c" / "libdir"
    assert not paths.installed()


def test_clean_stale_scratch_removes_only_dirs_of_dead_owners(tmp_path):
    def scratch(name: str, owner: str | None) -> object:
        d = tmp_path / f"{launcher.SCRATCH_PREFIX}{name}"
        d.mkdir()
        if owner is not None:
            (d / launcher.OWNER_FILE).write_text(owner)
        return d

    dead = scratch("dead", "999999999 12345")  # no such pid
    reused = scratch("reused", f"{os.getpid()} 1")  # our pid, another start time
    mine = scratch("mine", launcher.process_tag(os.getpid()))
    legacy = scratch("legacy", None)
    running = scratch("running", "999999999 12345")
    (running / launcher.TORCS_FILE).write_text(launcher.process_tag(os.getpid()))
    removed = launcher.clean_stale_scratch(tmp_path)
    assert sorted(removed) == sorted([dead, reused])
    assert mine.is_dir() and legacy.is_dir() and running.is_dir()
    assert not dead.exists() and not reused.exists()


def test_non_loopback_addr_needs_the_flag():
    with pytest.raises(ValueError, match="allow_remote"):
        launcher.RaceConfig(addr="0.0.0.0")
    with pytest.raises(ValueError, match="not an IPv4 address"):
        launcher.RaceConfig(addr="localhost")
    assert launcher.RaceConfig(addr="0.0.0.0", allow_remote=True).addr == "0.0.0.0"
    assert launcher.RaceConfig(addr="127.0.0.2").addr == "127.0.0.2"


def test_missing_native_library_warns_and_native_mode_names_the_fix(monkeypatch):
    from torcs_bridge import host_call, native
    from torcs_bridge.batch_env import TorcsBatchEnv
    from torcs_bridge.pool import TorcsPool

    monkeypatch.setattr(native, "_lib", None)
    monkeypatch.setattr(native, "_load_error", None)
    monkeypatch.setattr(paths, "native_lib", lambda: None)
    with pytest.warns(RuntimeWarning, match="native TORCS step is not used .*install"):
        env = TorcsBatchEnv(1, pool=TorcsPool(1, prelaunch=False))
    assert env.host_call_mode in host_call.MODES
    env.close()
    with pytest.raises(RuntimeError, match="torcs_bridge.install"):
        TorcsBatchEnv(1, pool=TorcsPool(1, prelaunch=False), host_call_mode="native")


def test_make_batch_env_takes_its_step_mode_as_an_argument_and_keys_its_cache_by_it(
        monkeypatch):
    import torcs_bridge
    from torcs_bridge import batch_env

    monkeypatch.setenv("WOA_TORCS_HOST_CALL", "direct")  # read by no torcs_bridge module
    made = []
    try:
        for mode in ("io_callback", "direct", "io_callback"):
            env, _ = torcs_bridge.make_batch_env(n=1, purpose="step-mode-test", prelaunch=False,
                                                 step_mode=mode)
            made.append(env)
            assert env.host_call_mode == mode
        assert made[0] is made[2] and made[0] is not made[1]
        env, _ = torcs_bridge.make_batch_env(n=1, purpose="step-mode-test", prelaunch=False)
        made.append(env)
        assert env.host_call_mode == batch_env.default_step_mode()
    finally:
        for env in made:
            env.close()


def test_scr_server_refuses_lockstep_races():
    from torcs_bridge.server import ScrServer

    with pytest.raises(ValueError, match="race.mode: 'lockstep'.*'scr'"):
        ScrServer(launcher.RaceConfig(mode="lockstep"))


def test_lease_fixed_port_names_a_port_leased_by_another_run(tmp_path, monkeypatch):
    monkeypatch.setenv(paths.LOCK_DIR_ENV, str(tmp_path))
    lease = launcher.lease_port()
    try:
        with pytest.raises(launcher.TorcsError, match=f"port {lease.port} is leased by another"):
            launcher.lease_fixed_port(lease.port)
        with pytest.raises(ValueError, match="port: must lie in 1..65535"):
            launcher.lease_fixed_port(70000)
    finally:
        lease.release()


def test_drop_corrupt_builds_removes_only_changed_builds_in_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv(paths.CACHE_ENV, str(tmp_path))
    robot = tmp_path / "build" / "abc" / f"{paths.ROBOT_NAME}.so"
    lib = tmp_path / "native" / "def" / paths.NATIVE_LIB
    outside = tmp_path.parent / f"{tmp_path.name}-other" / "x" / paths.NATIVE_LIB
    for f in (robot, lib, outside):
        f.parent.mkdir(parents=True)
        f.write_bytes(b"built")
    stamp = {"build": str(robot.parent), "robot_sha256": paths.file_sha256(robot),
             "native_lib": str(lib), "native_sha256": "0" * 64}
    install.drop_corrupt_builds(stamp)
    assert robot.exists() and not lib.parent.exists()
    install.drop_corrupt_builds({"native_lib": str(outside), "native_sha256": "0" * 64})
    assert outside.exists()  # never outside the cache
    install.drop_corrupt_builds({})  # an old record without paths: nothing to do
