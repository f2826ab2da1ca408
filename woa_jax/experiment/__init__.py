"""The paper's experiment (Sections 4.3 and 5): the application that composes the optimiser
(`woa_jax`), DDPG (`ddpg_jax`) and the env backends (`sim_track`, `torcs_bridge`).

    from woa_jax.experiment import config, run_experiment
    result = run_experiment(config.resolve("smoke"), run_dir="runs/demo")

or, to use the ready-made DDPG fitness with `optimize` directly:

    from woa_jax import optimize
    from woa_jax.experiment import Experiment, search_space
    exp = Experiment(cfg, run_dir="runs/demo")
    res = optimize(exp.fitness, search_space("wide"), n_whales=4, n_iterations=2, seed=0)

Modules: `cli` (`python -m woa_jax.run`), `config` and `presets`, `hparams` (the search
spaces), `stages` (the protocol: `Experiment`), `calibration`, `training` (trainers and the
chunked, checkpointed training loop), `backends` (env factories), `executors` (local, Ray),
`records`, `runstore` (the run dir's files), `reporting` (tables, report.md, figures),
`progress`, `stats` and `runtime` (process-wide settings of the root).
"""

from woa_jax.experiment import config
from woa_jax.experiment.hparams import search_space
from woa_jax.experiment.stages import Experiment, make_ddpg_fitness, run_experiment, write_artefacts
from woa_jax.experiment.training import Engine, Interrupted

__all__ = ["Engine", "Experiment", "Interrupted", "config", "make_ddpg_fitness",
           "run_experiment", "search_space", "write_artefacts"]
