"""`python -m woa_jax.run` input handling: help, bad input before any training, resume checks."""

from __future__ import annotations

import pytest

from woa_jax.experiment import cli as run
from woa_jax.experiment import config as C


def _main(argv, capsys):
    rc = run.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_help_explains_presets_and_every_option(capsys):
    with pytest.raises(SystemExit) as e:
        run.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for word in ("smoke", "quick", "paper", "--resume", "--config", "Section 5.2", "report.md",
                 "Table 3", "bitwise"):
        assert word in text, word
    for f in C.FIELD_NAMES:
        if f not in ("ddpg", "progress"):
            assert run._flag(f) in text, f
    assert "--no-progress" in text and "--ddpg" in text


def test_unknown_preset_is_refused_with_choices(capsys):
    with pytest.raises(SystemExit) as e:
        run.main(["--preset", "huge"])
    assert e.value.code == 2
    assert "invalid choice: 'huge'" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (["--train-track", "monza"], ["option --train-track:", "allowed: aalborg, alpine-1"]),
    (["--preset", "smoke", "--warmup-steps", "100000"], ["option --warmup-steps:", "allowed"]),
    (["--whales", "1"], ["option --whales:", ">= 2"]),
    (["--whales", "0"], ["option --whales:", ">= 2"]),
    (["--actor-hidden", "a,b"], ["option --actor-hidden:", "comma-separated integers"]),
    (["--ddpg", "no_such_field=1"], ["option --ddpg:"]),
    (["--ddpg", "ou_dt"], ["option --ddpg:", "KEY=VALUE"]),
    (["--torcs-step-mode", "native"], ["option --torcs-step-mode:", "only with backend"]),
    (["--platform", "tpu"], ["option --platform:", "JAX runs on"]),
])
def test_bad_input_fails_before_training(argv, words, tmp_path, capsys):
    run_dir = tmp_path / "run"
    rc, _, err = _main([*argv, "--run-dir", str(run_dir)], capsys)
    assert rc == 2
    for w in words:
        assert w in err, (w, err)
    assert not run_dir.exists()  # nothing was started


def test_unwritable_run_dir(tmp_path, capsys):
    import os

    if os.geteuid() == 0:
        pytest.skip("root can write anywhere")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc, _, err = _main(["--preset", "smoke", "--run-dir", str(ro / "x")], capsys)
    finally:
        ro.chmod(0o700)
    assert rc == 2 and "option --run-dir: cannot write" in err


def test_run_dir_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    rc, _, err = _main(["--preset", "smoke", "--run-dir", str(f / "sub")], capsys)
    assert rc == 2 and "option --run-dir:" in err


@pytest.mark.parametrize("toml, flags, words", [
    ("n_whales = 0", [], ["option 'n_whales' (in ", ">= 2"]),
    ("n_whales = 4", ["--whales", "0"], ["option --whales:"]),  # the flag wins, and is named
    ("actor_hidden = [0]", [], ["option 'actor_hidden' (in "]),
    ("train_track = 'monza'", [], ["option 'train_track' (in ", "allowed: aalborg"]),
    ("[ddpg]\nnope = 1", [], ["option [ddpg] (in ", "unknown DDPGConfig field 'nope'"]),
    ("[ddpg]\nou_dt = 0.5", ["--ddpg", "nope=1"], ["option --ddpg:", "'nope'"]),
])
def test_errors_name_the_flag_or_the_toml_key_the_user_wrote(toml, flags, words, tmp_path,
                                                              capsys):
    f = tmp_path / "cfg.toml"
    f.write_text(toml + "\n")
    rc, _, err = _main(["--preset", "smoke", "--config", str(f), *flags, "--dry-run"], capsys)
    assert rc == 2
    for w in words:
        assert w in err, (w, err)
    assert "option 'n_whales'" not in err or not flags  # never the field for a flag
    assert err.count("\n") == 1 and "Traceback" not in err  # one line


def test_dry_run_prints_budget_and_config(tmp_path, capsys):
    cfgfile = tmp_path / "c.toml"
    cfgfile.write_text('n_whales = 3\nseed = 11\n')
    rc, out, _ = _main(["--preset", "smoke", "--config", str(cfgfile), "--episodes", "4",
                        "--dry-run", "--run-dir", str(tmp_path / "r")], capsys)
    assert rc == 0
    assert "trainings: 3 in the search (3 whales x 1 iterations) + 2 final" in out
    assert "env steps <=" in out and "agent updates <=" in out
    assert "seed = 11" in out and "episodes = 4" in out and "n_whales = 3" in out
    assert not (tmp_path / "r").exists()


def _stored_run(tmp_path, **kw):
    cfg = C.resolve("smoke", kw)
    d = tmp_path / "run"
    d.mkdir()
    (d / "config.toml").write_text(C.toml_text(cfg))
    return d


def test_resume_refuses_a_differing_config_naming_the_key(tmp_path, capsys):
    d = _stored_run(tmp_path, seed=3)
    rc, _, err = _main(["--resume", str(d), "--seed", "4"], capsys)
    assert rc == 2 and "differs" in err and "seed: stored 3, requested 4" in err
    rc, _, err = _main(["--resume", str(d), "--preset", "quick"], capsys)
    assert rc == 2 and "n_whales" in err and "preset" in err


def test_resume_takes_the_stored_config(tmp_path, capsys):
    d = _stored_run(tmp_path, seed=3, n_whales=3)
    args = run.build_parser().parse_args(["--resume", str(d), "--seed", "3",
                                          "--checkpoint-every-s", "5"])
    cfg, resume = run.config_from_args(args)
    assert resume and cfg.seed == 3 and cfg.n_whales == 3 and cfg.run_dir == str(d)
    assert cfg.checkpoint_every_s == 5.0  # does not change results: allowed


def test_resume_of_a_run_stored_before_lane_groups_keeps_one_batch(tmp_path):
    d = _stored_run(tmp_path)
    text = (d / "config.toml").read_text()
    (d / "config.toml").write_text("\n".join(
        ln for ln in text.splitlines() if not ln.startswith("lane_group")))
    cfg, resume = run.config_from_args(run.build_parser().parse_args(["--resume", str(d)]))
    assert resume and cfg.lane_group == -1  # as that run computed: one vmapped batch
    from woa_jax.experiment import runstore

    runstore.prepare_run_dir(d, cfg, resume=True)  # the run dir's own check agrees


def test_resume_needs_a_run_dir(tmp_path, capsys):
    rc, _, err = _main(["--resume", str(tmp_path)], capsys)
    assert rc == 2 and "option --resume:" in err and "config.toml" in err


def test_live_progress_display_shows_phase_whales_best_and_eta():
    import io

    import numpy as np
    from rich.console import Console

    from woa_jax.experiment.progress import RunProgress

    buf = io.StringIO()
    with RunProgress(6, console=Console(file=buf, force_terminal=True, width=140)) as p:
        p.phase("search (2 whales x 2 iterations)")
        p.update(np.array([0.5, 0.25]))
        p.set_best(12.5)
    out = buf.getvalue()
    for s in ("search (2 whales x 2 iterations)", "50%", "25%", "best fitness 12.5", "ETA"):
        assert s in out, s


def test_the_woa_jax_console_command_runs_the_cli():
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = shutil.which("woa-jax") or str(Path(sys.executable).with_name("woa-jax"))
    assert Path(exe).is_file(), "woa-jax not installed: pip install -e . creates it"
    done = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "--preset {smoke,quick,paper}" in done.stdout
    bad = subprocess.run([exe, "--preset", "nope"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "nope" in bad.stderr


def test_every_package_is_marked_typed():
    import importlib.resources

    for pkg in ("woa_jax", "ddpg_jax", "sim_track", "torcs_bridge"):
        assert importlib.resources.files(pkg).joinpath("py.typed").is_file(), pkg


@pytest.mark.parametrize("argv, words", [
    (["--ddpg", "nope=1"], ["unknown DDPGConfig field 'nope'", "allowed:", "ou_sigma"]),
    (["--ddpg", "buffer_capacity=1000"], ["buffer_capacity is set by the option",
                                          "'buffer_size'", "--buffer-size"]),
    (["--ddpg", "noise=ou"], ["noise is set by the option 'noise'"]),
    (["--ddpg", "ou_sigma=abc"], ["ou_sigma must be a list of numbers", "got 'abc'"]),
    (["--ddpg", "brake_burst_steps=2.5"], ["brake_burst_steps must be an integer"]),
    (["--ddpg", "ou_theta=[0.1,0.1,0.1]", "--steer-theta", "0"], ["'steer_theta'"]),
])
def test_ddpg_table_is_validated_like_every_option(argv, words, tmp_path, capsys):
    rc, _, err = _main([*argv, "--run-dir", str(tmp_path / "run"), "--dry-run"], capsys)
    assert rc == 2
    for w in words:
        assert w in err, (w, err)


def test_ddpg_owned_fields_name_existing_options_and_a_free_field_passes(tmp_path, capsys):
    for field_name, opt in C.DDPG_SET_BY_OPTIONS.items():
        assert opt in C.FIELD_NAMES, (field_name, opt)
    rc, out, err = _main(["--ddpg", "ou_sigma=[0.1,0.2,0.2]", "--run-dir",
                          str(tmp_path / "run"), "--dry-run"], capsys)
    assert rc == 0, err


def test_ddpg_config_sets_exactly_the_owned_fields():
    """training.ddpg_config builds the fields DDPG_SET_BY_OPTIONS lists (plus the noise's OU
    constants), so the two cannot drift apart."""
    import ast
    import inspect
    import textwrap

    from woa_jax.experiment import training

    tree = ast.parse(textwrap.dedent(inspect.getsource(training.ddpg_config)))
    keywords = {k.arg for node in ast.walk(tree) if isinstance(node, ast.Call)
                for k in node.keywords if k.arg}
    assert set(C.DDPG_SET_BY_OPTIONS) <= keywords, set(C.DDPG_SET_BY_OPTIONS) - keywords


def test_runtime_choices_are_resolved_written_to_toml_and_read_back(tmp_path, capsys):
    import tomllib

    import jax

    from woa_jax.experiment import runtime

    rc, out, _ = _main(["--preset", "smoke", "--compile-cache", "off", "--dry-run",
                        "--run-dir", str(tmp_path / "r")], capsys)
    assert rc == 0
    text = out[out.index("preset = "):]
    stored = tomllib.loads(text)
    here = jax.default_backend()
    assert stored["platform"] == here and stored["compile_cache"] == "off"
    assert stored["lane_group"] == (1 if here == "cpu" else -1)  # the number, not 0 (auto)
    assert stored["deterministic"] in (True, False) and stored["torcs_step_mode"] == ""
    cfg = C.from_dict(stored)
    assert C.toml_text(cfg) == text.rstrip("\n") + "\n"  # a lossless round trip
    assert runtime.resolve(cfg) == cfg  # a resolved config resolves to itself
    torcs = runtime.resolve(C.resolve("smoke", {"backend": "torcs"}))
    assert torcs.torcs_step_mode in C.TORCS_STEP_MODES and torcs.lane_group == -1
    assert C.from_dict(tomllib.loads(C.toml_text(torcs))) == torcs.replace(run_dir="")


def test_resume_on_another_platform_is_refused_naming_it(tmp_path, capsys):
    from woa_jax.experiment import runtime

    d = tmp_path / "run"
    d.mkdir()
    cfg = runtime.resolve(C.resolve("smoke"))
    (d / "config.toml").write_text(C.toml_text(cfg.replace(platform="gpu")))
    rc, _, err = _main(["--resume", str(d)], capsys)
    assert rc == 2 and "differs from the stored one in platform" in err
    assert f"platform: stored 'gpu', requested {cfg.platform!r}" in err
    (d / "config.toml").write_text(C.toml_text(cfg))
    args = run.build_parser().parse_args(["--resume", str(d), "--torcs-step-mode", "native",
                                          "--backend", "torcs"])
    with pytest.raises(C.ConfigError, match="backend"):  # a result-changing option differs
        run.config_from_args(args)
    resumed, _ = run.config_from_args(run.build_parser().parse_args(
        ["--resume", str(d), "--compile-cache", "/elsewhere"]))  # changes no result: allowed
    assert resumed.compile_cache == "/elsewhere" and resumed.platform == cfg.platform


def test_resume_of_a_config_stored_before_the_runtime_was_recorded(tmp_path):
    """No platform, deterministic, torcs_step_mode or compile_cache keys, lane_group 0
    (auto): it resumes, with auto resolved on this platform as that run's code did."""
    d = _stored_run(tmp_path)
    text = (d / "config.toml").read_text()
    new = ("platform", "deterministic", "torcs_step_mode", "compile_cache")
    (d / "config.toml").write_text("\n".join(
        ln for ln in text.splitlines() if not ln.startswith(new)))
    assert "lane_group = 0" in text
    cfg, resume = run.config_from_args(run.build_parser().parse_args(["--resume", str(d)]))
    assert resume and cfg.lane_group == C.auto_lane_group("jaxsim", cfg.platform)
    from woa_jax.experiment import runstore

    runstore.prepare_run_dir(d, cfg, resume=True)  # the run dir's own check agrees


# ---- a whole run in-process on the probe env (seconds): logging, a full or read-only disk ----

PROBE_ARGS = ["--preset", "smoke", "--whales", "2", "--iterations", "1", "--episodes", "3",
              "--max-steps", "8", "--warmup-steps", "8", "--chunk-steps", "5", "--seeds", "1",
              "--val-episodes", "2", "--val-max-steps", "8", "--actor-hidden", "8",
              "--critic-hidden", "8,8", "--buffer-size", "512", "--checkpoint-every-s", "0",
              "--no-calibrate"]
_PROBE_TRAINERS: dict = {}  # compiled once for these tests (they share one config)


@pytest.fixture
def probe_cli(monkeypatch):
    """run.main on the probe env of test_experiment_protocol (reward 1 per step)."""
    from tests.test_experiment_protocol import probe_factory
    from woa_jax.experiment.training import Engine

    def engine(cfg):
        eng = Engine(cfg, env_factory=probe_factory)
        eng._trainers = _PROBE_TRAINERS
        return eng

    monkeypatch.setattr(run, "Engine", engine)
    return lambda argv, capsys: _main([*PROBE_ARGS, *argv], capsys)


def test_quiet_shows_no_progress_and_verbose_shows_debug(probe_cli, tmp_path, capsys):
    rc, out, err = probe_cli(["--run-dir", str(tmp_path / "default")], capsys)
    assert rc == 0, err
    assert "trainings: 2 in the search" in out and "best whale: fitness 24" in out
    assert "trainings | best" in err and "checkpoint written" not in err  # progress lines
    rc, out, err = probe_cli(["--quiet", "--run-dir", str(tmp_path / "quiet")], capsys)
    assert rc == 0 and out == "" and err == ""  # no progress, budget or summary lines
    assert (tmp_path / "quiet" / "report.md").is_file()
    rc, out, err = probe_cli(["-v", "--run-dir", str(tmp_path / "verbose")], capsys)
    assert rc == 0 and "checkpoint written: " in err and "trainings | best" in err


def test_a_notebook_sees_messages_and_silences_them_with_the_logging_level(capsys,
                                                                         monkeypatch):
    """Without the CLI (a fresh kernel: no logging configured) messages and progress lines
    show on stderr; the logger's level or RunProgress(quiet=True) silences them."""
    import logging

    from woa_jax.experiment.progress import RunProgress

    logger = logging.getLogger("woa_jax.experiment")
    monkeypatch.setattr(logging.root, "handlers", [])  # pytest's capture handlers
    monkeypatch.setattr(logger, "handlers", [])  # an earlier test's CLI handlers
    monkeypatch.setattr(logger, "propagate", True)
    monkeypatch.setattr(logger, "level", logging.NOTSET)

    def shown(**kw):
        with RunProgress(4, enabled=False, **kw) as p:
            p.phase("search")
            p.message("hello")
        return capsys.readouterr().err

    err = shown()
    assert "hello" in err and "0.00/4 trainings" in err
    assert shown(quiet=True) == ""
    logger.setLevel(logging.WARNING)
    assert shown() == ""


def test_a_full_disk_mid_run_is_one_line_and_the_run_resumes(probe_cli, tmp_path, capsys,
                                                             monkeypatch):
    import errno
    import os

    real, calls = os.fsync, []

    def fsync(fd):
        calls.append(fd)
        if len(calls) > 6:  # config.toml, the probe and a few writes (file and folder) pass
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    d = tmp_path / "run"
    monkeypatch.setattr(os, "fsync", fsync)
    rc, _, err = probe_cli(["--quiet", "--run-dir", str(d)], capsys)  # stderr: the error only
    monkeypatch.setattr(os, "fsync", real)
    assert rc == 1, err
    assert err.startswith("error: cannot write the run dir") and err.count("\n") == 1, err
    assert "No space left on device" in err and f"({d}/" in err  # the file it was writing
    assert f"resume with: python -m woa_jax.run --resume {d}" in err
    rc, out, err = probe_cli(["--resume", str(d)], capsys)  # space again: it resumes
    assert rc == 0 and "best whale: fitness 24" in out, err


def test_a_full_disk_while_the_run_dir_is_made_is_one_line(probe_cli, tmp_path, capsys,
                                                           monkeypatch):
    import errno
    import os

    real = os.fsync

    def fsync(fd):  # the disk fills up at config.toml (its temp file), after the probe
        if ".config.toml." in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    d = tmp_path / "run"
    monkeypatch.setattr(os, "fsync", fsync)
    rc, _, err = probe_cli(["--quiet", "--run-dir", str(d)], capsys)
    monkeypatch.undo()
    assert rc == 1 and err.count("\n") == 1, err
    assert err.startswith(f"error: cannot write the run dir {d}: No space left on device"), err


@pytest.mark.parametrize("resume", [False, True])
def test_a_read_only_run_dir_is_refused_before_anything_starts(probe_cli, tmp_path, capsys,
                                                                monkeypatch, resume):
    """The writer is mocked (EROFS), as root writes through chmod; see the next test."""
    import errno
    import os

    from woa_jax.experiment import runstore

    d = _stored_run(tmp_path, **dict(zip(
        ["n_whales", "n_iterations", "episodes", "max_steps", "warmup_steps", "chunk_steps",
         "n_seeds", "val_episodes", "val_max_steps", "actor_hidden", "critic_hidden",
         "buffer_size", "checkpoint_every_s"],
        [2, 1, 3, 8, 8, 5, 1, 2, 8, [8], [8, 8], 512, 0.0], strict=True))) if resume else \
        tmp_path / "new"

    def read_only(path, data):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    monkeypatch.setattr(runstore, "atomic_write_bytes", read_only)
    started = []
    monkeypatch.setattr(run.Experiment, "run", lambda self: started.append(1))
    argv = ["--resume", str(d)] if resume else ["--run-dir", str(d)]
    rc, _, err = probe_cli(argv, capsys)
    assert rc == 2 and not started
    flag = "--resume" if resume else "--run-dir"
    assert err.startswith(f"error: option {flag}: cannot write to") and err.count("\n") == 1
    assert "Read-only file system" in err


def test_a_chmod_read_only_run_dir_is_refused_on_resume(tmp_path, capsys):
    import os

    d = _stored_run(tmp_path)
    d.chmod(0o500)
    try:
        if os.access(d, os.W_OK):
            pytest.skip("this user writes through chmod 500 (root): the mocked test above "
                        "covers the check")
        rc, _, err = _main(["--resume", str(d), "--no-calibrate"], capsys)
    finally:
        d.chmod(0o700)
    assert rc == 2 and "option --resume: cannot write" in err
