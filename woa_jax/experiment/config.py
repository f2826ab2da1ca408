"""The experiment's configuration: presets, TOML files, flags, validation, resume checks.

One flat, frozen `ExperimentConfig` holds every knob of the paper's protocol (Section 5).
It is resolved from, in increasing priority: the preset's defaults, a TOML file, and the
command-line flags. `validate` rejects bad input before any training, with a message that
names the option and the allowed values.

Presets (`woa_jax.experiment.presets`):

- ``smoke``: every stage and artefact in under two minutes on a 2-core CPU. Tiny networks
  (32 units, not Table 3's 300/600), 2 whales, 1 WOA iteration, a few short episodes.
  It proves the plumbing, not learning.
- ``quick`` (the default): a run on a 2-core CPU that shows real learning in well under an
  hour; its budget was picked from measured throughput (see docs/notes/issue-5.md).
- ``paper``: Section 5.2 exactly: 8 whales, 10 iterations, 2000 episodes of at most 100,000
  steps, Table 3 networks (300/300 actor, 600/600 critic), a 100,000-transition buffer,
  validation for 10 episodes of at most 10,000 steps. Meant for a GPU or a cluster.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from woa_jax.experiment.hparams import SPACES
from woa_jax.experiment.presets import PRESET_NAMES, PRESETS
from woa_jax.optimizers import OPTIMIZERS

BACKENDS = ("jaxsim", "torcs")
NOISES = ("annealed", "torcs", "lillicrap", "none")
WARMUP_ACTIONS = ("policy", "uniform")
EPISODE_RULES = ("paper", "reference")  # sim_track.rules.RULE_SETS
JAX_CARS = ("kinematic", "tyre_slip", "dynamic")  # sim_track.car's models of the JAX car
SHIPPED_TRACKS = ("aalborg", "alpine-1")
TORCS_STEP_MODES = ("native", "direct", "io_callback")  # torcs_bridge.batch_env.STEP_MODES
# Options that do not change results; they may differ on --resume. The TORCS step modes
# are bitwise the same step (tests/test_torcs_native.py); the compile cache holds programs.
NON_RESULT_KEYS = ("run_dir", "checkpoint_every_s", "progress", "torcs_step_mode",
                   "compile_cache")
# The runtime choices that `woa_jax.experiment.runtime.resolve` fills in at the root (from
# this process: JAX's platform, XLA_FLAGS, the TORCS build), so config.toml records them.
RUNTIME_KEYS = ("platform", "deterministic", "lane_group", "torcs_step_mode", "compile_cache")


class ConfigError(ValueError):
    """Bad experiment configuration; the message names the option and the allowed values."""

    @property
    def option(self) -> str | None:
        """The config name the message begins with ("option 'NAME': ..."), if any."""
        m = re.match(r"option '(\w+)'", str(self))
        return m.group(1) if m else None

    def naming(self, name: str) -> ConfigError:
        """The same error naming the option as `name` (the flag or the key the user wrote)."""
        return ConfigError(re.sub(r"^option '\w+'", lambda _: f"option {name}", str(self),
                                  count=1))


@dataclass(frozen=True)
class ExperimentConfig:
    """Every knob of the WOA-tunes-DDPG protocol (paper Sections 4.3 and 5)."""

    preset: str = "quick"
    backend: str = "jaxsim"
    validate_backend: str = ""  # "" = same as backend
    train_track: str = "aalborg"
    val_track: str = "alpine-1"
    space: str = "wide"
    optimizer: str = "woa"
    n_whales: int = 8
    n_iterations: int = 10
    episodes: int = 2000
    max_steps: int = 100_000
    total_steps: int = 0  # 0 = the paper's budget form (episodes); > 0 = steps per whale
    random_start: bool = False  # training episodes start anywhere on the track (jaxsim)
    start_speed_kmh: float = 0.0  # > 0: flying training starts at 0..this km/h (jaxsim)
    episode_rules: str = "paper"  # sim_track.rules: when an episode ends (both backends)
    no_progress_steps: int = -1  # -1 = the rule set's own
    gear_down_margin_kmh: float = 0.0  # the shared gearbox's hysteresis (both backends)
    jax_car: str = "kinematic"  # the JAX car's model (jaxsim only; TORCS has its own car)
    walls: bool = False  # TORCS's walls hold the JAX car at the track's barriers (jaxsim)
    val_episodes: int = 10
    val_max_steps: int = 10_000
    val_random_start: bool = False  # validation episodes start anywhere (jaxsim)
    n_seeds: int = 3
    seed: int = 0
    actor_hidden: tuple[int, ...] = (300, 300)
    critic_hidden: tuple[int, ...] = (600, 600)
    noise: str = "annealed"
    explore_steps: int = 100_000  # eps 1 -> 0 over these env steps per whale; 0 = never
    stochastic_brake: float = 0.0
    steer_theta: float = -1.0  # -1 = the noise's own (annealed/torcs 0.6, lillicrap 0.15)
    brake_burst_rate: float = 0.0
    reward_scale: float = 1.0
    actor_preact_penalty: float = 0.0
    target_noise: float = 0.0
    twin_critics: bool = False
    policy_delay: int = 1
    n_step: int = 1
    pedal_head: bool = False
    warmup_actions: str = "policy"
    final_init: str = "3e-3"  # output-layer init half-width (Table 3), or fan_in
    buffer_size: int = 100_000
    warmup_steps: int = 1_000
    chunk_steps: int = 1_000
    lane_group: int = 0  # 0 = auto (resolved: 1 on a CPU, else -1); -1 = one batch; jaxsim only
    batch_bucket_step: int = 32  # minibatch buckets step, 2 step, ... (lane groups of 1); 0 = pad
    checkpoint_every_s: float = 60.0
    platform: str = ""  # "" = resolved: the platform JAX computes on here (cpu, gpu, tpu)
    deterministic: bool = True  # single-threaded Eigen on the CPU (the XLA flag), as the CLI
    torcs_step_mode: str = ""  # "" = resolved: native when built, else a Python host call
    compile_cache: str = ""  # JAX's persistent compilation cache dir; "" or "off": not set
    run_dir: str = ""  # "" = runs/<preset>-<timestamp>
    progress: bool = True
    ddpg: dict[str, Any] = field(default_factory=dict)  # extra DDPGConfig fields

    def replace(self, **changes: Any) -> ExperimentConfig:
        """A copy with some fields changed (configs are never mutated)."""
        return dataclasses.replace(self, **changes)

    @property
    def resolved_validate_backend(self) -> str:
        """The backend the validation runs on."""
        return self.validate_backend or self.backend

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists) for TOML/JSON."""
        out = dataclasses.asdict(self)
        for k, v in out.items():
            if isinstance(v, tuple):
                out[k] = list(v)
        return out


HELP = {
    "preset": "smoke | quick | paper: the budget to start from (flags override it)",
    "backend": "jaxsim (pure-JAX car, default) | torcs (real TORCS, needs the robot)",
    "validate_backend": "backend of the validation runs; default: the training backend",
    "train_track": "training track (paper: aalborg); a shipped name or a TORCS track XML path",
    "val_track": "validation track (paper: alpine-1); a shipped name or a track XML path",
    "space": "search space: wide (default: holds the reference and the paper's optimum) | "
    "paper (Table 2 exactly)",
    "optimizer": "woa (default, the paper) | random | pso (evosax) | tpe (Optuna) | cma_es "
    "(evosax): the search, with the same budget (n_whales trainings per iteration, "
    'n_iterations iterations); pso, tpe and cma_es need pip install ".[hpo]"',
    "n_whales": "WOA population size (paper: 8); the trainings per iteration of any optimizer",
    "n_iterations": "WOA iterations (paper: 10)",
    "episodes": "training episodes per whale (paper: 2000)",
    "max_steps": "maximum steps of a training episode (paper: 100000)",
    "total_steps": "if > 0: train each whale for exactly this many env steps instead of "
    "`episodes` episodes (0 = the paper's episode budget)",
    "episode_rules": "when an episode ends, on both backends and in validation "
    "(sim_track.rules): paper (off the road ends it, as Section 5.2; backwards; no progress "
    "for 100 steps) | reference (the DDPG-on-TORCS reference code: off the road does not end "
    "it, the car drives on the verge and the reward's -Vx|trackPos| punishes it; backwards "
    "ends it; no-progress rule off). The JAX car ends an episode past its barrier stand-in",
    "gear_down_margin_kmh": "the automatic gearbox's hysteresis in km/h, on both backends "
    "and in validation (sim_track.gearbox): shift down only this far below a threshold (0, "
    "the default: gym_torcs' rule, which hunts between two gears at a threshold under a "
    "held small brake; 3 makes the JAX car's launch and pedal traces match TORCS's, see "
    "benchmarks.sim_vs_torcs)",
    "jax_car": "the JAX car's model (--backend jaxsim; TORCS drives its own car): kinematic "
    "(the default: a kinematic bicycle with a grip limit) | tyre_slip (plus a yaw lag, "
    "front-tyre scrub and brakes that lock under throttle) | dynamic (axle tyre forces from "
    "TORCS's magic formula, yaw inertia and the tyre force's lag behind the pedals: with "
    "--gear-down-margin-kmh 3 every manoeuvre of benchmarks.sim_vs_torcs within issue 13's "
    "tolerances, and more of the laps its agents learn hold in TORCS, see "
    "benchmarks.agent_transfer; about 0.8x the env steps per second; it learns laps more "
    "slowly: seed 0's quick run on it lapped nothing within 100k steps)",
    "walls": "the JAX car meets TORCS's walls (--backend jaxsim; sim_track.walls): at each "
    "side's barrier from the track XML a car slides along the wall, or sticks at it, as "
    "TORCS's does, and under --episode-rules reference an episode no longer ends at the JAX "
    "car's barrier stand-in (|trackPos| 1.6). Under the reference rules add "
    "--no-progress-steps 100, or a stuck car waits out its episode on both backends",
    "no_progress_steps": "override the rule set's no-progress rule: end an episode after "
    "this many consecutive steps below 5 km/h of progress (0 = never; -1 = the set's own)",
    "random_start": "start each training episode at one of 64 points along the track "
    "(jaxsim only; default: the start line, as the paper)",
    "start_speed_kmh": "flying training starts (jaxsim only): each training episode starts "
    "at one of 1,024 points along the track (implies random_start), rolling at a speed of "
    "0..this km/h, so the critic sees every corner at many speeds (0 = at rest, the paper's)",
    "val_random_start": "start each validation episode at one of 64 points along the track "
    "(jaxsim only; with the fixed start line, a greedy agent's episodes on the JAX car are "
    "identical)",
    "val_episodes": "greedy validation episodes per agent (paper: 10)",
    "val_max_steps": "maximum steps of a validation episode (paper: 10000)",
    "n_seeds": "seeds of the final best-vs-reference trainings (paper: 1)",
    "seed": "master seed (WOA, trainings and validations derive from it)",
    "actor_hidden": "actor hidden widths, comma separated (Table 3: 300,300)",
    "critic_hidden": "critic hidden widths, comma separated (Table 3: 600,600)",
    "noise": "exploration (ddpg_jax.noise): annealed (default; the DDPG-on-TORCS reference "
    "code the paper follows: a + eps (theta (mu - a) + sigma N) on the action, steer "
    "(0.6, 0, 0.3), accel (1, 0.5, 0.1), brake (1, -0.1, 0.05)) | torcs (an OU state with "
    "those values added to the actor, as before) | lillicrap (OU theta 0.15, sigma 0.2, "
    "mu 0) | none (greedy). All are scaled by eps, see explore_steps",
    "explore_steps": "eps falls linearly from 1 to 0 over this many env steps of a whale "
    "(the reference code: 100000), so the behaviour policy ends as the greedy one that is "
    "validated; 0 = eps stays 1 (validation then runs the actor plus the noise's mean)",
    "stochastic_brake": "annealed noise: probability per step that the brake is explored "
    "around 0.2 (theta 1, sigma 0.1) instead (the reference code's option, 0.1 there)",
    "steer_theta": "override the noise's theta on the steer; with annealed noise 0 adds "
    "eps sigma N to the actor's steer instead of pulling it towards 0 (the reference "
    "code's 0.6 caps the mean steer at 0.4 at eps 1, a turning radius of ~18 m, wider than "
    "Aalborg's first corner); -1 = the noise's own",
    "brake_burst_rate": "annealed noise: probability per step (times eps) that a brake burst "
    "starts: 25 steps of the brake explored around 0.5 (theta 1, sigma 0.2); not in the "
    "paper or its reference code (ddpg_jax.noise); 0 = off",
    "reward_scale": "the replay's rewards are multiplied by this for learning (the fitness "
    "and every reported reward stay Eq. 15's); 1 = the paper",
    "actor_preact_penalty": "c > 0 adds c times the mean square of the actor's tanh/sigmoid "
    "pre-activations to its loss (keeps the heads out of saturation); 0 = the paper",
    "target_noise": "TD3's target policy smoothing: the TD target's next action gets "
    "N(0, s^2) noise (s times each action's half-range, clipped at 0.5 half-ranges); not in "
    "the paper (Fujimoto et al. 2018); 0 = the paper's DDPG",
    "twin_critics": "TD3's clipped double-Q: two critics of the paper's shape, the TD target "
    "takes the smaller, the actor follows the first (Fujimoto et al. 2018; not in the paper)",
    "policy_delay": "TD3: the actor and the target networks move on every d-th update only "
    "(TD3: 2); 1 = the paper's DDPG",
    "n_step": "TD targets sum the rewards of n consecutive steps of an episode before they "
    "bootstrap (y = R + gamma^n Q'; as D4PG, no off-policy correction); 1 = the paper",
    "pedal_head": "the actor's accel and brake come from one tanh output p: accel = max(p, 0), "
    "brake = max(-p, 0), so a driving actor brakes exactly 0 (two sigmoids under "
    "actor_preact_penalty drag a ~2 %% brake); not in the paper",
    "warmup_actions": "actions during the replay warm-up: policy (actor + noise) | uniform "
    "(uniform in the action box, as SB3's learning_starts)",
    "final_init": "output layers' init U[-x, x] (Table 3: 3e-3) or fan_in (1/sqrt(fan in), "
    "PyTorch's default)",
    "buffer_size": "replay buffer capacity per whale (paper: 100000)",
    "warmup_steps": "env steps per whale before learning starts",
    "chunk_steps": "env steps per jitted training chunk (progress and checkpoint grain)",
    "lane_group": "jaxsim: whales per vmapped lane group of the training program. 1 trains "
    "each whale in its own lane, so its result does not depend on which other whales share "
    "the program (a Ray split into chunks is bitwise the local run, on the CPU); -1 is one "
    "vmapped batch of the whole population (fastest on a GPU; on this project's 2-core CPU "
    "~10 %% faster for 64-unit nets, equal for Table 3 nets: benchmarks/lane_groups.py); "
    "0 = auto: 1 on a CPU, -1 on a GPU",
    "batch_bucket_step": "minibatch buckets: the DDPG update is compiled for batches of N, "
    "2N, ... up to the search's largest and each whale runs the smallest bucket that holds "
    "its own batch (masked to exactly its size), so it costs about what its own batch costs; "
    "needs lane groups of one whale (the CPU default); 0 = pad every whale to the largest "
    "batch (the code before issue 18; also what lane groups > 1 and TORCS use)",
    "checkpoint_every_s": "seconds between mid-training checkpoints (0: after every chunk)",
    "platform": "the platform JAX computes on (cpu, gpu, tpu); default: the one JAX runs on "
    "here, recorded in config.toml, and a resume on another platform is refused (its "
    "numerics differ); choose it with JAX_PLATFORMS before the run starts",
    "deterministic": "single-threaded Eigen matmuls on the CPU (XLA_FLAGS "
    "--xla_cpu_multi_thread_eigen=false, the default): multi-threaded ones may round "
    "differently from one process to the next, which breaks bitwise resume; applied before "
    "JAX starts (a notebook whose JAX already runs without it is warned and records false)",
    "torcs_step_mode": "how a TORCS step is called (backend torcs): native (the C++ step, "
    "the default when built) | direct | io_callback (a Python host call per step, "
    "torcs_bridge.host_call); all three are bitwise the same step; default "
    "$WOA_TORCS_HOST_CALL, else native when built",
    "compile_cache": "JAX's persistent compilation cache dir (the command line's default: "
    "$WOA_JAX_COMPILE_CACHE or ~/.cache/woa_jax/xla; 'off' to disable): later runs and "
    "resumes skip most of the compile time; results are unchanged",
    "run_dir": "run directory (default runs/<preset>-<timestamp>)",
    "progress": "show the live progress display",
}


FIELD_NAMES = tuple(f.name for f in fields(ExperimentConfig))
_TUPLE_FIELDS = {"actor_hidden", "critic_hidden"}


def _coerce(name: str, value: Any) -> Any:
    """Turn a TOML/flag value into the field's type, or raise ConfigError naming it."""
    default = getattr(ExperimentConfig(), name)
    try:
        if name in _TUPLE_FIELDS:
            if isinstance(value, str):
                value = [v for v in value.replace(" ", "").split(",") if v]
            if not isinstance(value, list | tuple):
                raise TypeError
            return tuple(_strict_int(v) for v in value)
        if name == "ddpg":
            if not isinstance(value, dict):
                raise TypeError
            return dict(value)
        if isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise TypeError
                return value.lower() in ("true", "1", "yes")
            if not isinstance(value, bool):
                raise TypeError
            return value
        if isinstance(default, int):
            return _strict_int(value)
        if isinstance(default, float):
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if not isinstance(value, str):
            raise TypeError
        return value
    except (TypeError, ValueError) as err:
        kind = "comma-separated integers" if name in _TUPLE_FIELDS else type(default).__name__
        raise ConfigError(f"option {name!r}: expected {kind}, got {value!r}") from err


def _strict_int(v: Any) -> int:
    if isinstance(v, bool):
        raise TypeError
    if isinstance(v, float):
        if not v.is_integer():
            raise ValueError
        return int(v)
    return int(v)


def load_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Options from a TOML file: top-level keys named like the flags, plus a [ddpg] table."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"option 'config': no such file {str(p)!r}")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"option 'config': {str(p)!r} is not valid TOML: {err}") from err
    unknown = sorted(set(data) - set(FIELD_NAMES))
    if unknown:
        raise ConfigError(
            f"option 'config': unknown key(s) {unknown} in {str(p)!r}; "
            f"allowed: {', '.join(FIELD_NAMES)}"
        )
    return data


def resolve(preset: str | None = None, *layers: dict[str, Any]) -> ExperimentConfig:
    """Preset defaults, then each layer of options (TOML, flags) on top; validated.

    Args:
      preset: smoke | quick | paper (a layer's own ``preset`` key wins over it).
      layers: dicts of option name -> value, later ones win; ``None`` values are skipped.
    Returns:
      The validated config.
    """
    merged: dict[str, Any] = {}
    for layer in layers:
        merged.update({k: v for k, v in layer.items() if v is not None})
    name = merged.pop("preset", None) or preset or "quick"
    if name not in PRESETS:
        raise ConfigError(f"option 'preset': unknown preset {name!r}; allowed: "
                          f"{', '.join(PRESET_NAMES)}")
    values: dict[str, Any] = dict(PRESETS[name])
    for k, v in merged.items():
        if k not in FIELD_NAMES:
            raise ConfigError(f"unknown option {k!r}; allowed: {', '.join(FIELD_NAMES)}")
        values[k] = _coerce(k, v)
    cfg = ExperimentConfig(preset=name, **values)
    validate(cfg)
    return cfg


def final_init_value(text: str) -> float | str:
    """The DDPGConfig.final_init of option final_init: a float > 0 or "fan_in"."""
    if text == "fan_in":
        return text
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not v > 0.0:
        raise ConfigError(f"option 'final_init': {text!r}; allowed: a number > 0 or fan_in")
    return v


# DDPGConfig fields that top-level options set (`training.ddpg_config`): a [ddpg] entry for
# one of them would override the option unseen, so it is refused, naming the option
DDPG_SET_BY_OPTIONS = {
    "actor_hidden": "actor_hidden", "critic_hidden": "critic_hidden",
    "buffer_capacity": "buffer_size", "max_batch_size": "space",
    "warmup_steps": "warmup_steps", "n_episodes": "episodes", "total_steps": "total_steps",
    "max_episode_steps": "max_steps", "chunk_steps": "chunk_steps", "lane_group": "lane_group",
    "batch_buckets": "batch_bucket_step", "noise": "noise", "explore_steps": "explore_steps",
    "stochastic_brake": "stochastic_brake", "warmup_actions": "warmup_actions",
    "brake_burst_rate": "brake_burst_rate", "reward_scale": "reward_scale",
    "actor_preact_penalty": "actor_preact_penalty", "target_noise": "target_noise",
    "twin_critics": "twin_critics", "policy_delay": "policy_delay", "n_step": "n_step",
    "pedal_head": "pedal_head", "final_init": "final_init",
}


def _ddpg_kind(default: Any) -> tuple[str, Any]:
    """(what a [ddpg] value must be, a check) for a DDPGConfig field with this default."""
    num = lambda v: isinstance(v, int | float) and not isinstance(v, bool)  # noqa: E731
    if default is None:
        return "a list of numbers or null", lambda v: v is None or (
            isinstance(v, list | tuple) and all(num(x) for x in v))
    if isinstance(default, tuple):
        if all(isinstance(x, str) for x in default):
            return "a list of strings", lambda v: isinstance(v, list | tuple) and all(
                isinstance(x, str) for x in v)
        return "a list of numbers", lambda v: isinstance(v, list | tuple) and all(
            num(x) for x in v)
    if isinstance(default, bool):
        return "true or false", lambda v: isinstance(v, bool)
    if isinstance(default, int):
        return "an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)
    if isinstance(default, float):
        return "a number", num
    return "a string", lambda v: isinstance(v, str)


def check_ddpg(extra: dict[str, Any], steer_theta: float = -1.0) -> None:
    """Raise ConfigError for a [ddpg] table (or --ddpg KEY=VALUE) that names no DDPGConfig
    field, sets one that a top-level option owns, or gives a value of the wrong type."""
    from ddpg_jax import DDPGConfig

    defaults = {f.name: f.default for f in dataclasses.fields(DDPGConfig)}
    free = sorted(set(defaults) - set(DDPG_SET_BY_OPTIONS))
    for key, value in extra.items():
        if key in DDPG_SET_BY_OPTIONS:
            opt = DDPG_SET_BY_OPTIONS[key]
            raise ConfigError(f"option 'ddpg': {key} is set by the option {opt!r} (--"
                              f"{opt.replace('_', '-')}); set it there")
        if key not in defaults:
            raise ConfigError(f"option 'ddpg': unknown DDPGConfig field {key!r}; allowed: "
                              f"{', '.join(free)}")
        if key == "ou_theta" and steer_theta >= 0.0:
            raise ConfigError("option 'ddpg': ou_theta's steer entry is set by the option "
                              "'steer_theta'; give --steer-theta -1 to set ou_theta here")
        kind, ok = _ddpg_kind(defaults[key])
        if not ok(value):
            raise ConfigError(f"option 'ddpg': {key} must be {kind} (DDPGConfig's default "
                              f"{defaults[key]!r}), got {value!r}")


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"option {name!r}: {value!r} is not allowed; allowed: "
                          f"{', '.join(allowed)}")


def _track_ok(name: str, value: str) -> None:
    if value in SHIPPED_TRACKS or (value.endswith(".xml") and Path(value).is_file()):
        return
    raise ConfigError(
        f"option {name!r}: unknown track {value!r}; allowed: {', '.join(SHIPPED_TRACKS)} "
        "or the path of an existing TORCS track .xml file"
    )


def _positive(cfg: ExperimentConfig, names: tuple[str, ...], minimum: int = 1) -> None:
    for n in names:
        v = getattr(cfg, n)
        if v < minimum:
            raise ConfigError(f"option {n!r}: must be an integer >= {minimum}, got {v}")


def validate(cfg: ExperimentConfig) -> None:
    """Raise ConfigError, naming the option and the allowed values, for impossible input."""
    _choice("preset", cfg.preset, PRESET_NAMES)
    _choice("backend", cfg.backend, BACKENDS)
    if cfg.validate_backend:
        _choice("validate_backend", cfg.validate_backend, BACKENDS)
    _choice("space", cfg.space, SPACES)
    _choice("optimizer", cfg.optimizer, OPTIMIZERS)
    _choice("noise", cfg.noise, NOISES)
    _choice("warmup_actions", cfg.warmup_actions, WARMUP_ACTIONS)
    _choice("episode_rules", cfg.episode_rules, EPISODE_RULES)
    _choice("jax_car", cfg.jax_car, JAX_CARS)
    _positive(cfg, ("no_progress_steps",), -1)
    if not 0.0 <= cfg.gear_down_margin_kmh <= 20.0:
        raise ConfigError("option 'gear_down_margin_kmh': km/h from 0 (no hysteresis) to 20, "
                          f"got {cfg.gear_down_margin_kmh}")
    final_init_value(cfg.final_init)
    check_ddpg(cfg.ddpg, cfg.steer_theta)
    for name in ("stochastic_brake", "brake_burst_rate"):  # annealed-noise probabilities
        p = getattr(cfg, name)
        if not 0.0 <= p <= 1.0:
            raise ConfigError(f"option {name!r}: a probability in [0, 1], got {p}")
        if p > 0 and cfg.noise != "annealed":
            raise ConfigError(f"option {name!r}: only with noise annealed; allowed: 0 "
                              f"with noise {cfg.noise}")
    if cfg.steer_theta != -1.0 and not cfg.steer_theta >= 0.0:
        raise ConfigError(f"option 'steer_theta': a number >= 0, or -1 (the noise's own), got "
                          f"{cfg.steer_theta}")
    if not cfg.reward_scale > 0:
        raise ConfigError(f"option 'reward_scale': a number > 0, got {cfg.reward_scale}")
    if not cfg.actor_preact_penalty >= 0:
        raise ConfigError("option 'actor_preact_penalty': a number >= 0, got "
                          f"{cfg.actor_preact_penalty}")
    if not cfg.target_noise >= 0:
        raise ConfigError(f"option 'target_noise': a number >= 0, got {cfg.target_noise}")
    _positive(cfg, ("policy_delay", "n_step"))
    if cfg.random_start and cfg.backend != "jaxsim":
        raise ConfigError("option 'random_start': only with backend jaxsim; allowed: false "
                          f"with backend {cfg.backend}")
    if not 0.0 <= cfg.start_speed_kmh <= 300.0:
        raise ConfigError("option 'start_speed_kmh': km/h from 0 (starts at rest) to 300, got "
                          f"{cfg.start_speed_kmh}")
    if cfg.start_speed_kmh > 0 and cfg.backend != "jaxsim":
        raise ConfigError("option 'start_speed_kmh': only with backend jaxsim (TORCS starts "
                          f"on the grid); allowed: 0 with backend {cfg.backend}")
    if cfg.val_random_start and cfg.resolved_validate_backend != "jaxsim":
        raise ConfigError("option 'val_random_start': only with validate_backend jaxsim; "
                          "allowed: false with torcs")
    _track_ok("train_track", cfg.train_track)
    _track_ok("val_track", cfg.val_track)
    _positive(cfg, ("n_whales",), 2)
    _positive(cfg, ("n_iterations", "episodes", "max_steps", "val_episodes", "val_max_steps",
                    "n_seeds", "buffer_size", "chunk_steps"))
    _positive(cfg, ("warmup_steps", "seed", "total_steps", "explore_steps"), 0)
    _positive(cfg, ("lane_group",), -1)
    _positive(cfg, ("batch_bucket_step",), 0)
    if cfg.torcs_step_mode:
        _choice("torcs_step_mode", cfg.torcs_step_mode, TORCS_STEP_MODES)
        if "torcs" not in (cfg.backend, cfg.resolved_validate_backend):
            raise ConfigError("option 'torcs_step_mode': only with backend or validate_backend "
                              "torcs; allowed: '' (unset) with jaxsim")
    if cfg.lane_group > 0 and cfg.backend != "jaxsim":
        raise ConfigError("option 'lane_group': only with backend jaxsim (TORCS steps all its "
                          f"instances as one batch); allowed: 0 or -1 with backend "
                          f"{cfg.backend}")
    if len(cfg.critic_hidden) != 2:
        raise ConfigError(f"option 'critic_hidden': needs exactly two widths (the action "
                          f"enters the second layer), got {cfg.critic_hidden}")
    for n in _TUPLE_FIELDS:
        widths = getattr(cfg, n)
        if not widths or any(w < 1 for w in widths):
            raise ConfigError(f"option {n!r}: needs one or more widths >= 1, got {widths}")
    if cfg.checkpoint_every_s < 0:
        raise ConfigError("option 'checkpoint_every_s': must be >= 0 (0 = every chunk)")
    per_training = training_steps_max(cfg)
    if cfg.warmup_steps >= per_training:
        raise ConfigError(
            f"option 'warmup_steps': {cfg.warmup_steps} >= the whole training budget "
            f"({per_training} env steps per whale); no learning would happen; allowed: "
            f"warmup_steps < {per_training}"
        )
    if cfg.buffer_size < 512:
        raise ConfigError(f"option 'buffer_size': {cfg.buffer_size} is smaller than the largest "
                          "batch size of the search spaces (512); allowed: >= 512")


# What a stored config written before an option existed ran with, where that is not the
# option's default: runs before lane groups computed the population as one vmapped batch.
LEGACY_DEFAULTS: dict[str, Any] = {"lane_group": -1, "explore_steps": 0, "episode_rules": "paper",
                                   "no_progress_steps": -1, "stochastic_brake": 0.0,
                                   "warmup_actions": "policy", "final_init": "3e-3",
                                   "batch_bucket_step": 0}


def with_legacy_defaults(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored config dict with the options it predates set to what its run used."""
    return {**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in stored}, **stored}


def auto_lane_group(backend: str, platform: str) -> int:
    """What lane_group 0 (auto) resolves to: 1 for the JAX car on a CPU, else -1."""
    return 1 if backend == "jaxsim" and platform == "cpu" else -1


def diff(stored: dict[str, Any], requested: dict[str, Any]) -> list[str]:
    """Keys (results-changing ones only) whose values differ between two config dicts.

    A stored config written before the runtime was resolved (issue 15) has no platform (or
    "") and no deterministic key, and may hold lane_group 0 (auto): its run computed on the
    platform that resumes it, with what auto gave there and the flag as its process had it,
    so those compare equal to the requested resolved values (as such runs resumed before).
    """
    stored = with_legacy_defaults(stored)
    for k in ("platform", "deterministic"):  # not recorded
        if stored.get(k) in (None, ""):
            stored[k] = requested.get(k, "")
    if stored.get("lane_group") == 0 and requested.get("platform"):
        stored["lane_group"] = auto_lane_group(stored.get("backend", "jaxsim"),
                                               requested["platform"])
    keys = sorted((set(stored) | set(requested)) - set(NON_RESULT_KEYS))
    # a key missing from a stored config (written before the option existed) had its default
    dflt = ExperimentConfig().to_dict()
    return [k for k in keys if _norm(stored.get(k, dflt.get(k))) != _norm(
        requested.get(k, dflt.get(k)))]


def _norm(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def toml_text(cfg: ExperimentConfig) -> str:
    """The config as TOML (without run_dir), as written to RUN_DIR/config.toml."""
    import tomli_w

    return tomli_w.dumps({k: v for k, v in cfg.to_dict().items() if k != "run_dir"})


def from_dict(data: dict[str, Any]) -> ExperimentConfig:
    """Rebuild a config from `to_dict` output (as stored in a run dir)."""
    values = {k: _coerce(k, v) for k, v in data.items() if k != "preset"}
    cfg = ExperimentConfig(preset=data.get("preset", "quick"), **values)
    validate(cfg)
    return cfg


def training_steps_max(cfg: ExperimentConfig) -> int:
    """Upper bound of one whale's env steps in one training."""
    return cfg.total_steps if cfg.total_steps > 0 else cfg.episodes * cfg.max_steps


def budget(cfg: ExperimentConfig) -> dict[str, int]:
    """Upper bounds of the run's work: trainings, env steps and agent updates."""
    n_train_search = cfg.n_whales * cfg.n_iterations  # iteration 0 = initial population
    n_train_final = 2 * cfg.n_seeds
    per_training = training_steps_max(cfg)
    trainings = n_train_search + n_train_final
    train_steps = trainings * per_training
    val_steps = n_train_final * cfg.val_episodes * cfg.val_max_steps
    updates = trainings * max(per_training - cfg.warmup_steps, 0)
    return dict(
        trainings=trainings,
        search_trainings=n_train_search,
        final_trainings=n_train_final,
        train_env_steps_max=train_steps,
        val_env_steps_max=val_steps,
        updates_max=updates,
    )
