"""`python -m woa_jax.run`: the paper's experiment end to end (tune, validate, report, resume).

WOA searches DDPG's five hyperparameters (fitness: a whale's accumulated training reward on
the training track); the best whale's and the reference (Lillicrap) hyperparameters then
train fresh agents over several seeds, validated greedily on the validation track; the run
directory receives Tables 5 and 6, Figs. 4, 5 and 7, the WOA convergence and whale
positions, every whale's record, and report.md.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import shlex
import signal
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

from sim_track.tracks import load_track
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment import runtime
from woa_jax.experiment.backends import check_backend
from woa_jax.experiment.calibration import calibrate, estimate
from woa_jax.experiment.config import HELP, ConfigError, ExperimentConfig
from woa_jax.experiment.executors import EXECUTORS, make_executor
from woa_jax.experiment.hparams import SPACES
from woa_jax.experiment.presets import PRESET_NAMES, PRESETS
from woa_jax.experiment.progress import StdStream
from woa_jax.experiment.reporting import report
from woa_jax.experiment.runstore import SEARCH_FILE
from woa_jax.experiment.stages import Experiment
from woa_jax.experiment.training import Engine, Interrupted, ddpg_config
from woa_jax.optimizers import OPTIMIZERS

log = logging.getLogger(__name__)  # the command's own lines (stdout)

# flag name -> config field (flags are the field names with dashes, except these)
ALIASES = {"n_whales": "whales", "n_iterations": "iterations", "n_seeds": "seeds"}

EPILOG = """presets:
  smoke   plumbing check, every artefact in < 2 min on a 2-core CPU: 2 whales x 1 iteration,
          3 episodes of <= 100 steps, tiny 32-unit networks (not Table 3), 1 seed.
  quick   the default: real learning in well under an hour on a 2-core CPU (budget picked
          from measured throughput; see docs/notes/issue-5.md): {quick}
  paper   Section 5.2: 8 whales x 10 iterations, 2000 episodes of <= 100,000 steps, Table 3
          networks (300/300, 600/600), 100,000-transition buffer; validation 10 episodes of
          <= 10,000 steps. Meant for a GPU or a cluster.
  Precedence: preset < --config FILE.toml < flags. The resolved config is written to
  RUN_DIR/config.toml (reusable with --config).

resume:
  python -m woa_jax.run --resume RUN_DIR      continues a run killed at any moment from its
  last checkpoint (WOA iteration, training chunk) and ends bitwise equal (CPU) to an
  uninterrupted run; options that change results must match the stored config (the
  differing keys are named). Ctrl-C stops cleanly after the current chunk, with a checkpoint
  (exit status 130); a second Ctrl-C stops at once.

messages: -q/--quiet shows warnings and errors only; -v adds debug lines. Errors are one
  line: bad input (exit 2), a full or read-only disk (exit 1).

cluster (Ray, optional: pip install ".[ray]"):
  --executor ray runs each WOA iteration's whales as Ray tasks (chunks of whales, one
  vmapped program each); --ray-address auto joins the cluster of `ray start`. Pass the same
  executor options again with --resume. See README.md, "Run on a cluster".

outputs (RUN_DIR): report.md, table5.md/.csv, table6.md/.csv, fig4_train_reward.png,
  fig5_train_steps.png, fig7_validation.png, convergence.png, whale_positions.png,
  whales.json/.csv, result.json, config.toml, plus checkpoints (woa/, evals/, final/).
"""


def _show(v: Any) -> str:
    return ",".join(map(str, v)) if isinstance(v, tuple) else str(v)


def _flag(field: str) -> str:
    return "--" + ALIASES.get(field, field).replace("_", "-")


def build_parser() -> argparse.ArgumentParser:
    """The CLI parser; every ExperimentConfig field is a flag (default: unset)."""
    q = PRESETS["quick"]
    quick = (f"{q['n_whales']} whales x {q['n_iterations']} iterations, "
             + (f"{q['total_steps']} steps per whale" if q.get("total_steps")
                else f"{q['episodes']} episodes of <= {q['max_steps']} steps")
             + f", networks {q['actor_hidden']}/{q['critic_hidden']}, {q['n_seeds']} seeds")
    p = argparse.ArgumentParser(
        prog="python -m woa_jax.run",
        description=__doc__.split("\n\n")[1] if "\n\n" in __doc__ else __doc__,
        epilog=EPILOG.format(quick=quick),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", metavar="FILE.toml",
                   help="TOML file of options: keys are the config names (as in a run's "
                        "config.toml: the flags with underscores, and n_whales, n_iterations, "
                        "n_seeds for --whales, --iterations, --seeds), plus a [ddpg] table "
                        "of ddpg_jax.DDPGConfig fields")
    p.add_argument("--resume", metavar="RUN_DIR", help="resume the run in RUN_DIR")
    p.add_argument("--dry-run", action="store_true",
                   help="validate the options, print the config and budget, and exit")
    p.add_argument("--no-calibrate", action="store_true",
                   help="skip the short timing calibration before the run")
    p.add_argument("--ddpg", action="append", default=[], metavar="KEY=VALUE",
                   help="set a ddpg_jax.DDPGConfig field (TOML value), e.g. --ddpg ou_dt=0.5")
    for f in cfgmod.FIELD_NAMES:
        if f in ("ddpg", "progress"):
            continue
        default = getattr(ExperimentConfig(), f)
        kw: dict[str, Any] = {"dest": f, "default": None, "help": HELP.get(f, "")}
        if f in PRESETS["quick"]:
            kw["help"] += " [" + ", ".join(
                f"{n}: {_show(PRESETS[n].get(f, default))}" for n in PRESETS) + "]"
        if f == "preset":
            kw["choices"] = PRESET_NAMES
        elif f in ("backend", "validate_backend"):
            kw["choices"] = cfgmod.BACKENDS
        elif f == "space":
            kw["choices"] = SPACES
        elif f == "noise":
            kw["choices"] = cfgmod.NOISES
        elif f == "warmup_actions":
            kw["choices"] = cfgmod.WARMUP_ACTIONS
        elif f == "optimizer":
            kw["choices"] = OPTIMIZERS
        elif f == "jax_car":
            kw["choices"] = cfgmod.JAX_CARS
        elif f == "torcs_step_mode":
            kw["choices"] = cfgmod.TORCS_STEP_MODES
        elif f == "compile_cache":
            kw["metavar"] = "DIR"
        elif f == "platform":
            kw["metavar"] = "NAME"
        elif isinstance(default, bool):
            kw.update(action="store_const", const=True)
        elif isinstance(default, int):
            kw.update(type=int, metavar="N")
        elif isinstance(default, float):
            kw.update(type=float, metavar="X")
        elif isinstance(default, tuple):
            kw["metavar"] = "W,W"
        elif f.endswith("track"):
            kw["metavar"] = "TRACK"
        p.add_argument(_flag(f), **kw)
    p.add_argument("--no-deterministic", dest="deterministic", action="store_const",
                   const=False, default=None, help="multi-threaded Eigen on the CPU (XLA's "
                   "default) instead of " + HELP["deterministic"])
    p.add_argument("--no-progress", dest="progress", action="store_const", const=False,
                   default=None, help="no live progress display (log lines only)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="warnings and errors only: no progress, budget or summary lines")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="also debug messages (checkpoints written, trainings reused)")
    add_executor_args(p)
    return p


def add_executor_args(p: argparse.ArgumentParser) -> None:
    """--executor and the Ray options (they do not change results)."""
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where the search's trainings run: local (one vmapped program per "
                        "iteration, default) | ray (chunks of whales as Ray tasks)")
    p.add_argument("--ray-address", metavar="auto|HOST:PORT", default=None,
                   help="Ray cluster to join (default: start a local Ray on this machine)")
    p.add_argument("--ray-chunk-size", type=int, metavar="N", default=0,
                   help="whales per Ray task (default 0: one chunk per worker)")
    p.add_argument("--ray-max-retries", type=int, metavar="N", default=3,
                   help="reruns of a task whose worker died (default 3)")
    p.add_argument("--ray-cpus-per-task", type=float, metavar="X", default=1.0,
                   help="CPUs a Ray task reserves (default 1; TORCS: ~1 per whale of a chunk)")


def _ddpg_overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"option 'ddpg': expected KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = tomllib.loads(f"v = {v}")["v"]
        except tomllib.TOMLDecodeError as err:
            if not v.strip().replace("_", "").replace("-", "").isalnum():
                raise ConfigError(f"option 'ddpg': {v!r} is not a TOML value (for {k})") from err
            out[k.strip()] = v.strip()  # a bare word: the string (checked against the field)
    return out


def config_from_args(args: argparse.Namespace) -> tuple[ExperimentConfig, bool]:
    """Resolve preset, TOML file and flags (and the stored config on --resume), and the
    runtime choices (`runtime.resolve`) before the resume check, which compares them too."""
    flags = {f: getattr(args, f, None) for f in cfgmod.FIELD_NAMES if f != "ddpg"}
    toml = cfgmod.load_toml(args.config) if args.config else {}
    extra = _ddpg_overrides(args.ddpg)
    if extra:
        flags["ddpg"] = {**toml.get("ddpg", {}), **extra}
    if not args.resume:
        return _runtime(cfgmod.resolve(None, toml, flags)), False
    run_dir = Path(args.resume)
    stored_path = run_dir / "config.toml"
    if not stored_path.is_file():
        raise ConfigError(f"option 'resume': {str(run_dir)!r} holds no config.toml; allowed: "
                          "a run directory made by python -m woa_jax.run")
    stored = cfgmod.with_legacy_defaults(cfgmod.load_toml(stored_path))
    if flags.get("run_dir") and Path(flags["run_dir"]) != run_dir:
        raise ConfigError("option 'run_dir': differs from --resume; give only --resume RUN_DIR")
    flags["run_dir"] = str(run_dir)
    explicit_preset = flags.get("preset") or toml.get("preset")
    # the platform and this machine's choices are resolved again, so the check below sees them
    base = {} if explicit_preset else {k: v for k, v in stored.items() if k not in (
        "platform", "torcs_step_mode", "compile_cache")}
    cfg = _runtime(cfgmod.resolve(stored.get("preset"), base, toml, flags))
    differ = cfgmod.diff(stored, cfg.to_dict())
    if differ:
        detail = "; ".join(f"{k}: stored {stored.get(k)!r}, requested {cfg.to_dict()[k]!r}"
                           for k in differ)
        raise ConfigError(f"option 'resume': the requested config differs from the stored one "
                          f"in {', '.join(differ)} ({detail}); refusing to resume")
    return cfg, True


def _runtime(cfg: ExperimentConfig) -> ExperimentConfig:
    if not cfg.compile_cache:
        cfg = cfg.replace(compile_cache=runtime.default_compile_cache())
    return runtime.resolve(cfg)


def as_given(err: ConfigError, args: argparse.Namespace) -> ConfigError:
    """`err` naming the option as the user gave it: the flag typed (``--whales``), else the
    key of the --config file (``'n_whales' (in FILE)``), else the config name."""
    name = err.option
    if name is None:
        return err
    if name in ("config", "resume"):
        return err.naming(f"--{name}")
    try:
        toml = cfgmod.load_toml(args.config) if args.config else {}
    except ConfigError:
        toml = {}
    if name == "ddpg":
        keys = [item.split("=", 1)[0].strip() for item in args.ddpg]
        if args.ddpg and ("ddpg" not in toml or any(k and k in str(err) for k in keys)):
            return err.naming("--ddpg")
        return err.naming(f"[ddpg] (in {args.config})") if "ddpg" in toml else err
    if getattr(args, name, None) is not None:
        return err.naming(_flag(name))
    if name in toml:
        return err.naming(f"{name!r} (in {args.config})")
    return err


def preflight(cfg: ExperimentConfig) -> None:
    """Checks that need the packages (backend installed, DDPGConfig fields, tracks)."""
    check_backend(cfg.backend)
    check_backend(cfg.resolved_validate_backend)
    try:
        ddpg_config(cfg, 512)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"option 'ddpg' (DDPGConfig): {err}") from err
    for opt in ("train_track", "val_track"):
        try:
            load_track(getattr(cfg, opt))
        except Exception as err:  # noqa: BLE001
            raise ConfigError(f"option {opt!r}: cannot load track {getattr(cfg, opt)!r} "
                              f"({err}); allowed: aalborg, alpine-1 or a TORCS track .xml") from err


def _minutes(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def budget_lines(cfg: ExperimentConfig, run_dir: Path) -> list[str]:
    """The run's work in trainings, env steps and updates (upper bounds), as lines."""
    b = cfgmod.budget(cfg)
    per = (f"{cfg.total_steps} steps" if cfg.total_steps
           else f"{cfg.episodes} episodes of <= {cfg.max_steps} steps")
    return [
        f"woa_jax.run: preset {cfg.preset}, backend {cfg.backend}, run dir {run_dir}",
        f"  trainings: {b['search_trainings']} in the search ({cfg.n_whales} whales x "
        f"{cfg.n_iterations} iterations) + {b['final_trainings']} final (optimised and "
        f"reference x {cfg.n_seeds} seeds) = {b['trainings']}, each {per}",
        f"  env steps <= {b['train_env_steps_max']:,} in training + "
        f"{b['val_env_steps_max']:,} in validation; agent updates <= {b['updates_max']:,}",
        f"  networks: actor {list(cfg.actor_hidden)}, critic {list(cfg.critic_hidden)}; "
        f"buffer {cfg.buffer_size:,}; warm-up {cfg.warmup_steps} steps",
    ]


def configure_logging(quiet: bool = False, verbose: bool = False) -> None:
    """The command's logging: its own lines on stdout, the experiment's on stderr; level
    WARNING with quiet, DEBUG with verbose, else INFO."""
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    for name, stream in (("woa_jax.experiment", "stderr"), (__name__, "stdout")):
        logger = logging.getLogger(name)
        for h in [h for h in logger.handlers if getattr(h, "woa_cli", False)]:
            logger.removeHandler(h)
        handler = StdStream(stream)
        handler.woa_cli = True
        logger.addHandler(handler)
        logger.setLevel(level)
        logger.propagate = False


# errors of a full or read-only disk: one line, not a traceback
DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit status (1: the disk failed, 2: bad input,
    130: interrupted)."""
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    configure_logging(args.quiet, args.verbose)
    with SigintStop() as stopper:
        return _main(args, argv, stopper)


def _main(args: argparse.Namespace, argv: list[str], stopper: SigintStop) -> int:
    exp = None
    try:
        cfg, resume = config_from_args(args)
        preflight(cfg)
        engine = Engine(cfg)
        executor = make_executor(args.executor, address=args.ray_address,
                                 chunk_size=args.ray_chunk_size,
                                 max_retries=args.ray_max_retries,
                                 cpus_per_task=args.ray_cpus_per_task, engine=engine,
                                 worker_env=runtime.worker_env(cfg))
        command = "python -m woa_jax.run " + shlex.join(argv)
        exp = Experiment(cfg, engine=engine, command=command.strip(), executor=executor)
        if args.dry_run:
            print("\n".join(budget_lines(cfg, exp.run_dir)))
            print(cfgmod.toml_text(cfg))
            return 0
        exp.prepare(resume=resume)
    except ConfigError as err:
        print(f"error: {as_given(err, args)}", file=sys.stderr)
        return 2
    except OSError as err:  # a full disk while the run dir is made
        if exp is None:
            raise
        return _disk_error(err, exp.run_dir)
    stopper.exp = exp
    resume_hint = f"resume with: python -m woa_jax.run --resume {exp.run_dir}"
    try:
        for line in budget_lines(cfg, exp.run_dir):
            log.info(line)
        if not args.no_calibrate and not (exp.run_dir / SEARCH_FILE).exists():
            t0 = time.monotonic()
            cal = calibrate(exp)
            est = estimate(cfg, cal)
            log.info(f"  calibration ({time.monotonic() - t0:.1f} s): compile "
                     f"{cal['compile_s']:.1f} s, {cal['pop_steps_per_s']:.0f} population "
                     f"steps/s ({cfg.n_whales} whales)")
            log.info(f"  estimated time <= {_minutes(est['total_s'])} (search <= "
                     f"{_minutes(est['search_s'])}, final <= {_minutes(est['final_s'])}, "
                     f"validation ~{_minutes(est['validation_s'])}, compiles "
                     f"~{_minutes(est['compile_s'])}); episodes that end early make it "
                     "shorter")
        result = exp.run()
    except Interrupted as err:
        print(f"interrupted: {err}; {resume_hint}", file=sys.stderr)
        return 130
    except OSError as err:
        return _disk_error(err, exp.run_dir)
    s = result["search"]
    best = ", ".join(f"{k}={v:.4g}" for k, v in s["best_values"].items())
    log.info(f"best whale: fitness {s['best_fitness']:.4g}; {best}")
    log.info(report.verdict(result))
    if s.get("warning"):
        log.warning(f"warning: {s['warning']}")
    log.info(f"report: {exp.run_dir / 'report.md'}")
    return 0


def _disk_error(err: OSError, run_dir: Path) -> int:
    """One line for a full or read-only disk (exit status 1); any other OSError propagates."""
    if err.errno not in DISK_ERRNOS:
        raise err
    where = f" ({err.filename})" if err.filename else ""
    print(f"error: cannot write the run dir {run_dir}: {err.strerror}{where}; make room (or "
          f"make it writable) and resume with: python -m woa_jax.run --resume {run_dir}",
          file=sys.stderr)
    return 1


def _abort(text: str, exp: Experiment | None = None) -> None:
    """Print one line and end the process now, closing the run's TORCS processes first
    (the atexit hooks are skipped: JAX's may wait for the compile in the main thread)."""
    print(text, file=sys.stderr, flush=True)
    sys.stdout.flush()
    try:
        if exp is not None:
            exp.engine.close()
    finally:
        os._exit(130)


class SigintStop:
    """Ctrl-C during a run: the first stops it after the current chunk, with a checkpoint
    (`Experiment.stop_requested`); the second stops it at once. Both say so at once, also
    during a compile (minutes inside XLA, where Python's own handler would wait): a thread
    reads the signal from `signal.set_wakeup_fd`. Outside the main thread it does nothing."""

    def __init__(self) -> None:
        self.exp: Experiment | None = None
        self.count = 0
        self._on = False

    def __enter__(self) -> SigintStop:
        if threading.current_thread() is not threading.main_thread():
            return self
        self._r, self._w = os.pipe()
        os.set_blocking(self._w, False)
        self._old_fd = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)
        self._old = signal.signal(signal.SIGINT, lambda signum, frame: None)
        threading.Thread(target=self._watch, name="woa-jax-sigint", daemon=True).start()
        self._on = True
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._on:
            signal.signal(signal.SIGINT, self._old)
            signal.set_wakeup_fd(self._old_fd)
            os.close(self._w)  # the thread reads EOF and ends
            self._on = False

    def _watch(self) -> None:
        try:
            while data := os.read(self._r, 64):
                for signum in data:
                    if signum == signal.SIGINT:
                        self.interrupt()
        finally:
            os.close(self._r)

    def interrupt(self) -> None:
        """One Ctrl-C."""
        self.count += 1
        if self.exp is None:
            _abort("interrupted: stopped before the run started")
        elif self.count == 1:
            self.exp.stop_requested = True
            print("Ctrl-C: stopping after the current chunk with a checkpoint (Ctrl-C again "
                  "stops at once)", file=sys.stderr, flush=True)
        else:
            _abort("interrupted: stopped at once by a second Ctrl-C (the work since the last "
                   f"checkpoint is lost); resume with: python -m woa_jax.run --resume "
                   f"{self.exp.run_dir}", self.exp)


if __name__ == "__main__":
    sys.exit(main())
