"""Pure-JAX car (calibrated to TORCS's car1-trb1) on the real TORCS tracks, with the SCR
sensors and the paper reward.

Modules (imported explicitly, so ``sim_track.obs`` stays NumPy-only for the TORCS bridge):
``obs`` (the shared 29-value observation and Eq. 15 reward), ``rules`` (the shared episode
rules and their named sets "paper" and "reference", NumPy-only too), ``trackfile`` (TORCS XML
parser), ``tracks`` (``load_track``, ``stack_tracks``), ``car`` (car1-trb1's constants and
the step), ``gearbox`` (the gear-by-speed rule both backends use), ``sensors``, ``env``
(``SimTrackEnv``, gymnax-shaped), ``gym`` (gymnasium ids ``SimTrack-Aalborg-v0`` and
``SimTrack-Alpine1-v0``), ``render`` (PNG), ``make_data`` (regenerates ``data/``).
"""
