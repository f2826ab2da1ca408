"""`python -m woa_jax.run` (or the `woa-jax` command): the experiment's command line
(`woa_jax.experiment.cli`; it resolves the runtime, the deterministic CPU flag included,
before JAX starts its backend)."""

import sys

from woa_jax.experiment.cli import main


def console_main() -> int:
    """Run the experiment's command line."""
    return main()


if __name__ == "__main__":
    sys.exit(console_main())
