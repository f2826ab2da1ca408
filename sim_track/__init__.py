"""Pure-JAX kinematic car on the real TORCS tracks, with the SCR sensors and the paper reward."""
