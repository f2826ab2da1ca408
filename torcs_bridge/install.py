"""Install real TORCS and our robot: ``python -m torcs_bridge.install`` (idempotent).

Steps (each skipped when its result is already cached, ``--force`` redoes all):
1. ``apt-get install -y torcs`` when ``torcs-bin`` is missing (needs root), and g++, make,
   xz-utils when missing.
2. The TORCS headers, from Debian's source package, with a private sources list, lists dir
   and cache dir (the system's apt configuration is not touched); plib's ``sg.h``/``ul.h``
   from the ``libplib-dev`` .deb, unpacked privately. Only the needed headers are kept.
3. Build the robot (``make`` in ``torcs_bridge/robot``, output in the cache).
4. A private LIBDIR mirroring the system one with symlinks, plus ``drivers/woa_scr``;
   the batched env's native step (``make`` in ``torcs_bridge/native``: an XLA FFI handler
   built against ``jax.ffi.include_dir()``, output in the cache).
5. Verify with a short headless race on Aalborg; write ``install.json``.

Everything is written under ``$WOA_TORCS_CACHE`` (default ``~/.cache/woa-jax/torcs``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from torcs_bridge import paths

DEBIAN_MIRROR = "http://deb.debian.org/debian"
SUITE = "bookworm"
KEYRING = "/usr/share/keyrings/debian-archive-keyring.gpg"
HEADERS = (
    "src/interfaces/robot.h", "src/interfaces/raceman.h", "src/interfaces/car.h",
    "src/interfaces/track.h", "src/interfaces/graphic.h", "src/interfaces/simu.h",
    "src/libs/tgf/tgf.h", "src/linux/osspec.h", "src/libs/robottools/robottools.h",
)
MATH_HEADERS = "src/libs/math/"


class InstallError(RuntimeError):
    """One install step failed; the message says which and why."""


def log(msg: str) -> None:
    """Progress line on stderr."""
    print(f"[torcs_bridge.install] {msg}", file=sys.stderr, flush=True)


def run(cmd: list[str], step: str, **kw) -> subprocess.CompletedProcess:
    """Run a command; InstallError with its output tail on failure."""
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, **kw)
    except FileNotFoundError as e:
        raise InstallError(f"{step}: {cmd[0]} not found ({e})") from None
    if res.returncode != 0:
        tail = (res.stdout + res.stderr)[-3000:]
        raise InstallError(f"{step}: `{' '.join(cmd)}` failed ({res.returncode}):\n{tail}")
    return res


def ensure_torcs() -> None:
    """apt-get install torcs when torcs-bin is missing."""
    if paths.TORCS_BIN.exists():
        return
    if os.geteuid() != 0:
        raise InstallError("torcs is not installed and this is not root: apt-get install torcs")
    log("installing Debian's torcs (about 330 MB download)")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    run(["apt-get", "update"], "apt-get update", env=env)
    run(["apt-get", "install", "-y", "--no-install-recommends", "torcs"], "apt-get install",
        env=env)
    if not paths.TORCS_BIN.exists():
        raise InstallError(f"apt-get installed torcs but {paths.TORCS_BIN} is missing")


BUILD_TOOLS = {"g++": "g++", "make": "make", "xz": "xz-utils"}


def ensure_tools() -> None:
    """g++, make and xz (apt-get install when missing and root)."""
    missing = [pkg for tool, pkg in BUILD_TOOLS.items() if shutil.which(tool) is None]
    if not missing:
        return
    if os.geteuid() != 0:
        raise InstallError(f"missing build tools {missing}: apt-get install {' '.join(missing)}")
    log(f"installing build tools {missing}")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    run(["apt-get", "update"], "apt-get update", env=env)
    run(["apt-get", "install", "-y", "--no-install-recommends", *missing],
        "apt-get install build tools", env=env)


def _apt_opts(cache: Path) -> list[str]:
    apt = cache / "apt"
    return [
        "-o", f"Dir::Etc::sourcelist={apt / 'sources.list'}",
        "-o", "Dir::Etc::sourceparts=/nonexistent",
        "-o", f"Dir::State::Lists={apt / 'lists'}",
        "-o", f"Dir::Cache={apt / 'cache'}",
        "-o", "APT::Sandbox::User=root" if os.geteuid() == 0 else "Debug::NoLocking=1",
    ]


def _pkg_version(pkg: str, field: str) -> str:
    res = run(["dpkg-query", "-W", "-f", f"${{{field}}}", pkg], f"dpkg-query {pkg}")
    return res.stdout.strip()


def fetch_headers(cache: Path) -> Path:
    """Headers in cache/include (robot API, tgf, tmath, plib sg/ul); cached."""
    inc = cache / "include"
    if (inc / ".complete").exists():
        return inc
    apt = cache / "apt"
    for d in (apt / "lists" / "partial", apt / "cache" / "archives" / "partial", cache / "src"):
        d.mkdir(parents=True, exist_ok=True)
    keyring = f"[signed-by={KEYRING}] " if Path(KEYRING).exists() else ""
    (apt / "sources.list").write_text(
        f"deb {keyring}{DEBIAN_MIRROR} {SUITE} main\n"
        f"deb-src {keyring}{DEBIAN_MIRROR} {SUITE} main\n"
    )
    opts = _apt_opts(cache)
    src_version = _pkg_version("torcs", "source:Version")
    src = cache / "src"
    tarballs = sorted(src.glob("torcs_*.orig.tar.*"))
    if not tarballs:
        log("apt-get update (private lists)")
        run(["apt-get", *opts, "update"], "apt-get update (private)")
        log(f"apt-get source --download-only torcs={src_version} (about 390 MB)")
        run(["apt-get", *opts, "source", "--download-only", f"torcs={src_version}"],
            "apt-get source torcs", cwd=src)
        tarballs = sorted(src.glob("torcs_*.orig.tar.*"))
        if not tarballs:
            raise InstallError(f"apt-get source left no torcs_*.orig.tar.* in {src}")
    debs = sorted(src.glob("libplib-dev_*.deb"))
    if not debs:
        if not any((apt / "lists").glob("*Packages*")):
            run(["apt-get", *opts, "update"], "apt-get update (private)")
        run(["apt-get", *opts, "download", "libplib-dev"], "apt-get download libplib-dev",
            cwd=src)
        debs = sorted(src.glob("libplib-dev_*.deb"))
    log("extracting the needed headers")
    tmp = cache / "extract"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    members = [f"*/{h}" for h in HEADERS]
    run(["tar", "-xf", str(tarballs[-1]), "-C", str(tmp), "--wildcards", *members,
         f"*/{MATH_HEADERS}*.h"], "tar -x headers")
    tops = [d.name for d in tmp.iterdir() if (d / "src").is_dir()]
    if len(tops) != 1:
        raise InstallError(f"unexpected layout of {tarballs[-1].name}: {tops}")
    top = tops[0]
    run(["dpkg-deb", "-x", str(debs[-1]), str(tmp / "plib")], "dpkg-deb -x libplib-dev")
    shutil.rmtree(inc, ignore_errors=True)
    (inc / "tmath").mkdir(parents=True)
    (inc / "plib").mkdir()
    for h in HEADERS:
        shutil.copy(tmp / top / h, inc / Path(h).name)
    for h in (tmp / top / MATH_HEADERS).glob("*.h"):
        shutil.copy(h, inc / "tmath" / h.name)
    for h in ("sg.h", "ul.h"):
        shutil.copy(tmp / "plib" / "usr" / "include" / "plib" / h, inc / "plib" / h)
    shutil.rmtree(tmp, ignore_errors=True)
    (inc / ".complete").write_text(src_version + "\n")
    return inc


def source_hash() -> str:
    """Hash of the robot's sources and build file (rebuild when it changes)."""
    return paths.robot_source_hash()


def build_robot(cache: Path, inc: Path) -> Path:
    """make the robot into cache/build/<hash>; returns the dir with woa_scr.so."""
    out = cache / "build" / source_hash()
    if (out / f"{paths.ROBOT_NAME}.so").exists() and (out / "proto_check").exists():
        return out
    log(f"building the robot into {out}")
    run(["make", "-C", str(paths.ROBOT_SRC), f"TORCS_INCLUDE={inc}", f"BUILD_DIR={out}",
         f"TORCS_LIB={paths.SYSTEM_LIBDIR / 'lib'}"], "make robot")
    return out


def build_native(cache: Path) -> Path:
    """make the batched env's native step (an XLA FFI handler) into cache/native/<hash>."""
    import jax

    out = cache / "native" / paths.native_hash()
    lib = out / paths.NATIVE_LIB
    if not lib.exists():
        log(f"building the native env step into {out}")
        run(["make", "-C", str(paths.NATIVE_SRC), f"JAX_INCLUDE={jax.ffi.include_dir()}",
             f"BUILD_DIR={out}"], "make native step")
    for old in (cache / "native").iterdir():  # builds of other sources or JAX versions
        if old != out:
            shutil.rmtree(old, ignore_errors=True)
    return lib


def drop_corrupt_builds(stamp: dict) -> None:
    """Remove cached build outputs (their build dirs under the cache) that are no longer the
    files the stamp verified."""
    cache = paths.cache_dir().resolve()
    checks = []
    if stamp.get("build"):
        checks.append((Path(stamp["build"]) / f"{paths.ROBOT_NAME}.so", stamp.get("robot_sha256")))
    if stamp.get("native_lib"):
        checks.append((Path(stamp["native_lib"]), stamp.get("native_sha256")))
    for path, want in checks:
        inside = path.resolve().parent.parent.parent == cache  # cache/<kind>/<hash>/<file>
        if want and inside and path.is_file() and paths.file_sha256(path) != want:
            log(f"{path} is not the verified build: rebuilding it")
            shutil.rmtree(path.parent, ignore_errors=True)


def make_libdir(build: Path) -> Path:
    """The private LIBDIR: symlinks to the system one, plus drivers/woa_scr (rebuilt)."""
    lib = paths.private_libdir()
    tmp = lib.with_name("libdir.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "drivers" / paths.ROBOT_NAME).mkdir(parents=True)
    for entry in paths.SYSTEM_LIBDIR.iterdir():
        if entry.name != "drivers":
            os.symlink(entry, tmp / entry.name)
    for drv in (paths.SYSTEM_LIBDIR / "drivers").iterdir():
        os.symlink(drv, tmp / "drivers" / drv.name)
    shutil.copy(build / f"{paths.ROBOT_NAME}.so", tmp / "drivers" / paths.ROBOT_NAME)
    shutil.rmtree(lib, ignore_errors=True)
    tmp.rename(lib)
    return lib


def verify(steps: int = 200) -> dict:
    """A short headless race on Aalborg: handshake, steps, meta=1, ***shutdown***, exit 0."""
    from torcs_bridge.client import ScrClient
    from torcs_bridge.launcher import RaceConfig, TorcsProcess

    t0 = time.monotonic()
    proc = TorcsProcess(RaceConfig(track="aalborg", ident_ms=20000, step_ms=20000))
    try:
        cli = ScrClient(proc.port, alive=proc.alive, timeout_s=20.0, why=proc.failure_report)
        cli.identify(timeout_s=20.0)
        s = cli.recv_sensors()
        for _ in range(steps):
            s = cli.step(0.0, 0.5, 0.0, 1)
        shut = cli.end_episode(wait_s=20.0)
        proc.proc.wait(timeout=20)
        rc = proc.returncode()
        cli.close()
    except Exception as e:
        raise InstallError(f"verify race failed: {e}\n{proc.stderr_tail()}") from e
    finally:
        proc.close()
    if not shut or rc != 0:
        raise InstallError(f"verify race: shutdown seen={shut}, exit {rc}\n{proc.stderr_tail()}")
    if s["speedX"][0] <= 1.0:
        raise InstallError(f"verify race: the car did not move (speedX={s['speedX'][0]})")
    return {"steps": steps, "speedX_kmh": s["speedX"][0], "seconds": time.monotonic() - t0}


def install(force: bool = False, keep_source: bool = False) -> dict:
    """Run all steps; returns the install record (also written to install.json)."""
    cache = paths.cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    stamp = paths.read_stamp()
    problem = paths.install_problem()
    if (not force and problem is None and stamp and stamp.get("source_hash") == source_hash()
            and stamp.get("native_hash") == paths.native_hash()):
        log(f"already installed ({paths.stamp_path()})")
        return stamp
    if problem is not None and stamp is not None:
        log(f"reinstalling: {problem}")
        drop_corrupt_builds(stamp)
    if force:
        shutil.rmtree(cache / "include", ignore_errors=True)
        shutil.rmtree(cache / "build", ignore_errors=True)
        shutil.rmtree(cache / "native", ignore_errors=True)
    paths.stamp_path().unlink(missing_ok=True)
    t0 = time.monotonic()
    ensure_torcs()
    ensure_tools()
    inc = fetch_headers(cache)
    if not keep_source:
        for f in (cache / "src").glob("torcs_*.orig.tar.*"):
            f.unlink()
    build = build_robot(cache, inc)
    libdir = make_libdir(build)
    native = build_native(cache)
    log("verifying with a short headless race on Aalborg")
    check = verify()
    record = {
        "verified": True,
        "source_hash": source_hash(),
        "torcs_version": _pkg_version("torcs", "Version"),
        "libdir": str(libdir),
        "build": str(build),
        "native_hash": paths.native_hash(),
        "native_lib": str(native),
        "include": str(inc),
        "verify": check,
        "install_seconds": round(time.monotonic() - t0, 1),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    record["robot_sha256"] = paths.file_sha256(paths.robot_so())
    record["native_sha256"] = paths.file_sha256(native)
    paths.stamp_path().write_text(json.dumps(record, indent=2))
    log(f"done in {record['install_seconds']} s: {paths.stamp_path()}")
    return record


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    ap = argparse.ArgumentParser(prog="python -m torcs_bridge.install", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--force", action="store_true", help="redo every step")
    ap.add_argument("--keep-source", action="store_true",
                    help="keep the ~390 MB source tarball in the cache")
    ap.add_argument("--check", action="store_true", help="only report whether installed")
    args = ap.parse_args(argv)
    if args.check:
        problem = paths.install_problem()
        print("installed" if problem is None else f"not installed: {problem}")
        return 0 if problem is None else 1
    try:
        install(force=args.force, keep_source=args.keep_source)
    except InstallError as e:
        log(f"FAILED: {e}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
