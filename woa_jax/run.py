"""`python -m woa_jax.run` (or the `woa-jax` command): the experiment's command line
(`woa_jax.experiment.cli`; it resolves the runtime, the deterministic CPU flag included,
before JAX starts its backend)."""

import sys


def console_main() -> int:
    """Run the experiment's command line."""
    try:
        from woa_jax.experiment.cli import main
    except KeyboardInterrupt:  # Ctrl-C while the packages load: nothing started yet
        print("interrupted: stopped before the run started", file=sys.stderr)
        return 130
    return main()


if __name__ == "__main__":
    sys.exit(console_main())
