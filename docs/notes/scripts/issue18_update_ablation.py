"""Issue 18's ablation: one Table 3 whale's DDPG update (batch 64), with Adam or SGD, with or
without the soft target updates; 50 jitted updates per call, medians of 5 interleaved rounds.

    python docs/notes/scripts/issue18_update_ablation.py
"""

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from ddpg_jax import learner as L  # noqa: E402
from ddpg_jax.config import DDPGConfig  # noqa: E402
from ddpg_jax.losses import actor_loss, batch_mask, critic_loss, td_target  # noqa: E402
from ddpg_jax.replay import Batch  # noqa: E402

CFG = DDPGConfig(max_batch_size=64)  # Table 3 networks by default
D, A, B, K = 29, 3, 64, 50


def batch(k: jax.Array) -> Batch:
    ks = jax.random.split(k, 4)
    return Batch(obs=jax.random.normal(ks[0], (B, D)), action=jax.random.uniform(ks[1], (B, A)),
                 reward=jax.random.normal(ks[2], (B,)), next_obs=jax.random.normal(ks[3], (B, D)),
                 terminated=jnp.zeros((B,), bool))


def update(name: str):
    opt = L.make_optimizer()

    def step(ln: L.Learner, b: Batch) -> L.Learner:
        if name == "full":
            return L.ddpg_update(ln, b, 0.99, 1e-3, 64, CFG)[0]
        w = batch_mask(B, 64)
        y = td_target(ln.target_actor, ln.target_critic, b, 0.99, CFG, None)
        c_grad = jax.grad(critic_loss)(ln.critic, b, y, w, CFG)
        if name == "sgd":
            critic = jax.tree.map(lambda p, g: p - 1e-3 * g, ln.critic, c_grad)
            c_opt = ln.critic_opt
        else:
            c_upd, c_opt = opt.update(c_grad, ln.critic_opt, ln.critic)
            critic = optax.apply_updates(ln.critic, c_upd)
        a_grad = jax.grad(actor_loss)(ln.actor, critic, b, w, CFG)
        if name == "sgd":
            actor, a_opt = jax.tree.map(lambda p, g: p - 1e-4 * g, ln.actor, a_grad), ln.actor_opt
        else:
            a_upd, a_opt = opt.update(a_grad, ln.actor_opt, ln.actor)
            actor = optax.apply_updates(ln.actor, a_upd)
        if name == "no soft update":
            return L.Learner(actor, critic, ln.target_actor, ln.target_critic, a_opt, c_opt)
        return L.Learner(actor, critic, L.soft_update(ln.target_actor, actor, 1e-3),
                         L.soft_update(ln.target_critic, critic, 1e-3), a_opt, c_opt)

    @jax.jit
    def run(ln: L.Learner, k: jax.Array) -> L.Learner:
        return jax.lax.scan(lambda s, kk: (step(s, batch(kk)), None), ln, jax.random.split(k, K))[0]
    return run


ln = L.learner_init(jax.random.PRNGKey(0), D, 1e-4, 1e-3, CFG)
runs = {n: update(n) for n in ("full", "no soft update", "sgd")}
for f in runs.values():
    jax.block_until_ready(f(ln, jax.random.PRNGKey(0)))
times: dict[str, list[float]] = {n: [] for n in runs}
for r in range(5):
    for n, f in runs.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(ln, jax.random.PRNGKey(r)))
        times[n].append((time.perf_counter() - t0) / K * 1e6)
for n, ts in times.items():
    print(f"{n:15s} {np.median(ts):8.1f} us per update (rounds: {[round(t) for t in ts]})")
