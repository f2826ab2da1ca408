"""Real TORCS as a backend: our SCR robot (C++, GPL), headless launcher, client and envs.

Install once with ``python -m torcs_bridge.install``. See docs/interfaces.md ("Batched env").
"""
