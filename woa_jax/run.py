"""`python -m woa_jax.run`: the experiment's command line (`woa_jax.experiment.cli`)."""

import sys

from woa_jax.experiment.runtime import deterministic_cpu

if __name__ == "__main__":
    deterministic_cpu()  # before JAX starts its backend (importing it does not)
    from woa_jax.experiment.cli import main

    sys.exit(main())
