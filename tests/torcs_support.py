"""Shared marks and checks for the tests that drive real TORCS."""

from __future__ import annotations

import pytest

from torcs_bridge import paths


def torcs_marks(timeout_s: int) -> list:
    """Marks for a real-TORCS test module: `torcs`, a visible skip without TORCS, a timeout."""
    return [
        pytest.mark.torcs,
        pytest.mark.skipif(
            not paths.TORCS_BIN.exists(), reason=f"TORCS not installed ({paths.TORCS_BIN} missing)"
        ),
        pytest.mark.timeout(timeout_s),
    ]


@pytest.fixture(scope="module", autouse=True)
def robot_installed():
    """Fail (not skip) when TORCS is there but the project's robot was never installed."""
    problem = paths.install_problem()
    if problem is not None:
        pytest.fail(f"TORCS is installed but the robot is not usable ({problem}): run python -m "
                    "torcs_bridge.install")
