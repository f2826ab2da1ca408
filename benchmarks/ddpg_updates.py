"""Agent-updates/s of the population DDPG update (ddpg_jax) vs a plain PyTorch DDPG update.

One agent-update = one critic step (Eq. 10-11) + one actor step (Eq. 13) + one soft update of
both targets (Eq. 12, 14), batch 64, the paper's Table 3 networks (actor 29-300-300-3,
critic 29-600-(600+3)-1), Adam. JAX runs N agents as one vmapped, jitted update (the code
path of ddpg_jax.train: ddpg_jax.learner.ddpg_update); PyTorch runs N independent agents in
a Python loop (the usual way). Both do K updates per timed call on pre-generated batches.
GFLOP/s counts the matmul FLOPs one update needs (analytic, see ``update_flops``) against a
float32 matmul roofline (best of JAX and PyTorch on 2048^3) measured in the same run. At 8
whales the same scan with Adam and the soft updates replaced by a plain SGD step
(``sgd_update``) bounds what any optimiser implementation could reach.

    python -m benchmarks.ddpg_updates [--quick]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import optax

from ddpg_jax import REFERENCE_HP, DDPGConfig, HParams
from ddpg_jax.learner import Learner, ddpg_update, learner_init
from ddpg_jax.losses import actor_loss, batch_mask, critic_loss, td_target
from ddpg_jax.replay import Batch
from woa_jax.experiment.runstore import json_text

OBS, ACT, BATCH = 29, 3, 64
RESULTS = Path(__file__).resolve().parent / "results" / "ddpg_updates.json"


def update_flops(batch: int = BATCH, obs: int = OBS, act: int = ACT,
                 a_h: tuple[int, int] = (300, 300), c_h: tuple[int, int] = (600, 600)) -> int:
    """Matmul FLOPs (2 per multiply-add) one DDPG update needs; elementwise work excluded.

    Per sample: target actor + target critic forward (y, Eq. 11); critic forward, backward
    for dW of all layers and dX of the hidden layers (Eq. 10); actor forward, critic forward
    at mu(s) and its backward to the action only, actor backward (Eq. 13).
    """
    a1, a2 = a_h
    c1, c2 = c_h
    actor_fwd = obs * a1 + a1 * a2 + a2 * act
    critic_fwd = obs * c1 + (c1 + act) * c2 + c2
    critic_bwd = critic_fwd + (c2 + c1 * c2)          # dW all + dX out and layer 2
    critic_to_action = c2 + act * c2                   # dQ/da only
    actor_bwd = actor_fwd + (a2 * act + a1 * a2)       # dW all + dX out and layer 2
    mac = (actor_fwd + critic_fwd) + critic_fwd + critic_bwd + actor_fwd + critic_fwd \
        + critic_to_action + actor_bwd
    return 2 * batch * mac


def _timeit(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


# ---- JAX ------------------------------------------------------------------------------------
def sgd_update(learner, batch, gamma, tau, batch_size, config):
    """The update's gradients with a plain SGD step and no target update (same signature).

    Not DDPG: a bound on what any optimiser implementation could reach, since Adam and the
    soft updates are all that it leaves out.
    """
    w = batch_mask(batch.reward.shape[0], batch_size)
    y = td_target(learner.target_actor, learner.target_critic, batch, gamma, config)
    c_loss, c_grad = jax.value_and_grad(critic_loss)(learner.critic, batch, y, w)
    critic = jax.tree_util.tree_map(lambda p, g: p - REFERENCE_HP["critic_lr"] * g,
                                    learner.critic, c_grad)
    a_loss, a_grad = jax.value_and_grad(actor_loss)(learner.actor, critic, batch, w, config)
    actor = jax.tree_util.tree_map(lambda p, g: p - REFERENCE_HP["actor_lr"] * g,
                                   learner.actor, a_grad)
    return learner.replace(actor=actor, critic=critic), c_loss, a_loss


def _adam_and_soft_update(params, grads, opt_state, target, tau):
    """optax's Adam step (same state, same formula) and the soft target update, written as
    one elementwise pass per leaf, so XLA cannot leave any intermediate in memory."""
    b1, b2, eps = 0.9, 0.999, 1e-8  # optax.adam's defaults, as ddpg_jax uses them
    adam = opt_state.inner_state[0]
    count = optax.safe_int32_increment(adam.count)
    lr = opt_state.hyperparams["learning_rate"]
    c1, c2 = 1 - b1 ** count.astype(jnp.float32), 1 - b2 ** count.astype(jnp.float32)

    def leaf(p, g, m, v, t):
        m2, v2 = b1 * m + (1 - b1) * g, b2 * v + (1 - b2) * (g * g)
        p2 = p - lr * ((m2 / c1) / (jnp.sqrt(v2 / c2) + eps))
        return p2, m2, v2, tau * p2 + (1.0 - tau) * t

    out = jax.tree_util.tree_map(leaf, params, grads, adam.mu, adam.nu, target)
    p2, m2, v2, t2 = jax.tree_util.tree_transpose(
        jax.tree_util.tree_structure(params), jax.tree_util.tree_structure((0, 0, 0, 0)), out)
    adam = adam._replace(count=count, mu=m2, nu=v2)
    opt_state = opt_state._replace(count=optax.safe_int32_increment(opt_state.count),
                                   inner_state=(adam, *opt_state.inner_state[1:]))
    return p2, opt_state, t2


def fused_update(learner, batch, gamma, tau, batch_size, config):
    """The DDPG update with Adam and the soft update hand-fused per leaf (same signature)."""
    w = batch_mask(batch.reward.shape[0], batch_size)
    y = td_target(learner.target_actor, learner.target_critic, batch, gamma, config)
    c_loss, c_grad = jax.value_and_grad(critic_loss)(learner.critic, batch, y, w)
    critic, c_opt, t_critic = _adam_and_soft_update(learner.critic, c_grad, learner.critic_opt,
                                                    learner.target_critic, tau)
    a_loss, a_grad = jax.value_and_grad(actor_loss)(learner.actor, critic, batch, w, config)
    actor, a_opt, t_actor = _adam_and_soft_update(learner.actor, a_grad, learner.actor_opt,
                                                  learner.target_actor, tau)
    return Learner(actor, critic, t_actor, t_critic, a_opt, c_opt), c_loss, a_loss


def make_jax(n: int, k: int, update=ddpg_update):
    """A jitted function doing k population updates of n whales (lax.scan)."""
    cfg = DDPGConfig(max_batch_size=BATCH, n_episodes=1)
    hp = HParams.reference(n, batch_size=[BATCH] * n)
    keys = jax.random.split(jax.random.PRNGKey(0), n + 1)
    learner = jax.jit(jax.vmap(learner_init, in_axes=(0, None, 0, 0, None)),
                      static_argnums=(1, 4))(keys[1:], OBS, hp.actor_lr, hp.critic_lr, cfg)
    kb = jax.random.split(keys[0], 5)
    shp = (k, n, BATCH)
    batches = Batch(jax.random.normal(kb[0], (*shp, OBS)),
                    jax.random.uniform(kb[1], (*shp, ACT)),
                    jax.random.normal(kb[2], shp), jax.random.normal(kb[3], (*shp, OBS)),
                    jnp.zeros(shp))
    pop_update = jax.vmap(update, in_axes=(0, 0, 0, 0, 0, None))

    @jax.jit
    def run(lrn, bs):
        def body(l_, b):
            l2, cl, al = pop_update(l_, b, hp.gamma, hp.tau, hp.batch_size, cfg)
            return l2, cl.sum() + al.sum()
        return jax.lax.scan(body, lrn, bs)

    state = {"l": learner}

    def call():
        state["l"], losses = run(state["l"], batches)
        losses.block_until_ready()

    call()  # compile
    return call


def optimizer_free_bound(n: int, k: int, repeats: int, flops: int, roof: float) -> dict:
    """The DDPG update vs `fused_update` and `sgd_update`, interleaved: what a hand-fused
    Adam gains, and how far a free optimiser step goes."""
    calls = {"ddpg": make_jax(n, k), "fused": make_jax(n, k, fused_update),
             "sgd": make_jax(n, k, sgd_update)}
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, c in calls.items():
            times[name] += _timeit(c, 1)
    ups = {name: n * k / statistics.median(v) for name, v in times.items()}
    return {"n": n, "ddpg_updates_per_s": ups["ddpg"], "sgd_updates_per_s": ups["sgd"],
            "ratio": ups["sgd"] / ups["ddpg"],
            "fused_adam_updates_per_s": ups["fused"], "fused_ratio": ups["fused"] / ups["ddpg"],
            "fused_roofline_frac": ups["fused"] * flops / 1e9 / roof,
            "sgd_roofline_frac": ups["sgd"] * flops / 1e9 / roof}


def jax_small_matmul(reps: int = 200):
    """reps chained f32 [64, 600] x [600, 600] matmuls (the update's typical layer) in one jit."""
    w = jax.random.normal(jax.random.PRNGKey(1), (600, 600), jnp.float32) * 0.04
    x = jax.random.normal(jax.random.PRNGKey(2), (BATCH, 600), jnp.float32)
    f = jax.jit(lambda x0: jax.lax.fori_loop(0, reps, lambda i, h: h @ w, x0))
    f(x).block_until_ready()
    return lambda: f(x).block_until_ready()


def torch_small_matmul(reps: int = 200):
    """reps chained f32 [64, 600] x [600, 600] torch matmuls."""
    import torch
    w, x = torch.randn(600, 600) * 0.04, torch.randn(BATCH, 600)

    def run():
        h = x
        for _ in range(reps):
            h = h @ w
        return h
    run()
    return run


def jax_matmul(size: int):
    """A jitted f32 matmul of size^3 (returns a blocking call)."""
    a = jax.random.normal(jax.random.PRNGKey(0), (size, size), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    return lambda: f(a).block_until_ready()


# ---- PyTorch --------------------------------------------------------------------------------
def make_torch(n: int, k: int):
    """k updates of n independent plain-PyTorch DDPG agents (a Python loop over agents)."""
    import torch
    from torch import nn

    class Actor(nn.Module):
        def __init__(self):
            super().__init__()
            self.l1, self.l2 = nn.Linear(OBS, 300), nn.Linear(300, 300)
            self.out = nn.Linear(300, ACT)
            for p in self.out.parameters():
                nn.init.uniform_(p, -3e-3, 3e-3)

        def forward(self, s):
            h = torch.relu(self.l2(torch.relu(self.l1(s))))
            o = self.out(h)
            return torch.cat([torch.tanh(o[:, :1]), torch.sigmoid(o[:, 1:])], dim=1)

    class Critic(nn.Module):
        def __init__(self):
            super().__init__()
            self.l1, self.l2 = nn.Linear(OBS, 600), nn.Linear(600, 600)
            self.la, self.out = nn.Linear(ACT, 600, bias=False), nn.Linear(600, 1)
            for p in self.out.parameters():
                nn.init.uniform_(p, -3e-3, 3e-3)

        def forward(self, s, a):
            h = torch.relu(self.l1(s))
            return self.out(torch.relu(self.l2(h) + self.la(a))).squeeze(-1)

    torch.manual_seed(0)
    agents = []
    for _ in range(n):
        actor, critic = Actor(), Critic()
        ta, tc = Actor(), Critic()
        ta.load_state_dict(actor.state_dict())
        tc.load_state_dict(critic.state_dict())
        agents.append((actor, critic, ta, tc, torch.optim.Adam(actor.parameters(),
                                                        lr=REFERENCE_HP["actor_lr"]),
                       torch.optim.Adam(critic.parameters(), lr=REFERENCE_HP["critic_lr"])))
    g = torch.Generator().manual_seed(1)
    batches = [[(torch.randn(BATCH, OBS, generator=g), torch.rand(BATCH, ACT, generator=g),
                 torch.randn(BATCH, generator=g), torch.randn(BATCH, OBS, generator=g),
                 torch.zeros(BATCH)) for _ in range(n)] for _ in range(k)]
    gamma, tau = REFERENCE_HP["gamma"], REFERENCE_HP["tau"]

    def one(agent, batch):
        actor, critic, ta, tc, aopt, copt = agent
        s, a, r, s2, d = batch
        with torch.no_grad():
            y = r + gamma * (1 - d) * tc(s2, ta(s2))
        closs = ((y - critic(s, a)) ** 2).mean()
        copt.zero_grad()
        closs.backward()
        copt.step()
        aloss = -critic(s, actor(s)).mean()
        aopt.zero_grad()
        aloss.backward()
        aopt.step()
        with torch.no_grad():
            for net, tnet in ((actor, ta), (critic, tc)):
                for p, tp in zip(net.parameters(), tnet.parameters(), strict=True):
                    tp.mul_(1 - tau).add_(tau * p)

    def call():
        for bs in batches:
            for agent, batch in zip(agents, bs, strict=True):
                one(agent, batch)

    call()  # warm up
    return call


def torch_matmul(size: int):
    """A float32 torch matmul of size^3."""
    import torch
    a = torch.randn(size, size)
    (a @ a)
    return lambda: a @ a


def main() -> None:
    """Run the benchmark, print a table and write benchmarks/results/ddpg_updates.json."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few repeats (about a minute)")
    ap.add_argument("--pops", default="1,2,4,8,16")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    import torch
    torch_threads = sorted({1, os.cpu_count() or 1})
    torch.set_num_threads(os.cpu_count() or 1)
    pops = [int(x) for x in args.pops.split(",")]
    repeats = 3 if args.quick else 7
    load0 = os.getloadavg()
    flops = update_flops()

    mm = 2048
    mm_fl = 2 * mm**3
    fj, ft = jax_matmul(mm), torch_matmul(mm)
    tj, tt = [], []
    for _ in range(repeats):  # interleaved
        tj += _timeit(fj, 1)
        tt += _timeit(ft, 1)
    roof = {"jax_gflops": mm_fl / statistics.median(tj) / 1e9,
            "torch_gflops": mm_fl / statistics.median(tt) / 1e9}
    roof["gflops"] = max(roof["jax_gflops"], roof["torch_gflops"])
    reps, sm_fl = 200, 2 * BATCH * 600 * 600
    sj_, st_ = jax_small_matmul(reps), torch_small_matmul(reps)
    tsj, tst = [], []
    for _ in range(repeats):
        tsj += _timeit(sj_, 1)
        tst += _timeit(st_, 1)
    roof["small_64x600x600_jax_gflops"] = reps * sm_fl / statistics.median(tsj) / 1e9
    roof["small_64x600x600_torch_gflops"] = reps * sm_fl / statistics.median(tst) / 1e9
    print(f"f32 matmul 64x600x600 (the update's layer shape): JAX "
          f"{roof['small_64x600x600_jax_gflops']:.1f}, PyTorch "
          f"{roof['small_64x600x600_torch_gflops']:.1f} GFLOP/s")
    print(f"f32 matmul {mm}^3 roofline: JAX {roof['jax_gflops']:.1f}, "
          f"PyTorch {roof['torch_gflops']:.1f} GFLOP/s -> {roof['gflops']:.1f}")
    print(f"FLOPs per agent-update (matmul, analytic): {flops / 1e6:.1f} MFLOP")

    rows = []
    print(f"{'N':>3} {'JAX upd/s':>10} {'Torch upd/s':>12} {'ratio':>6} {'JAX GFLOP/s':>12} "
          f"{'%roof':>6} {'Torch GFLOP/s':>14}  (Torch: best of {torch_threads} threads)")
    for n in pops:
        k = max(4, (40 if args.quick else 100) // n)
        kt = max(2, (10 if args.quick else 25) // n)
        cj, ct = make_jax(n, k), make_torch(n, kt)
        sj, st = [], {t: [] for t in torch_threads}
        for _ in range(repeats):  # interleave JAX and PyTorch (each thread setting)
            sj += _timeit(cj, 1)
            for t in torch_threads:
                torch.set_num_threads(t)
                st[t] += _timeit(ct, 1)
        uj = n * k / statistics.median(sj)
        ut_by = {t: n * kt / statistics.median(v) for t, v in st.items()}
        best_t = max(ut_by, key=ut_by.get)  # the stronger PyTorch setting is the baseline
        ut = ut_by[best_t]
        row = {"n": n, "jax_updates_per_s": uj, "torch_updates_per_s": ut, "ratio": uj / ut,
               "torch_threads": best_t,
               "torch_updates_per_s_by_threads": {str(t): v for t, v in ut_by.items()},
               "jax_updates_per_s_best_of": n * k / min(sj),
               "torch_updates_per_s_best_of": n * kt / min(st[best_t]),
               "jax_gflops": uj * flops / 1e9, "torch_gflops": ut * flops / 1e9,
               "jax_roofline_frac": uj * flops / 1e9 / roof["gflops"],
               "torch_roofline_frac": ut * flops / 1e9 / roof["gflops"],
               "jax_updates_per_call": n * k, "torch_updates_per_call": n * kt,
               "jax_times_s": sj, "torch_times_s": {str(t): v for t, v in st.items()}}
        rows.append(row)
        print(f"{n:>3} {uj:>10.1f} {ut:>12.1f} {uj / ut:>6.2f} {row['jax_gflops']:>12.1f} "
              f"{100 * row['jax_roofline_frac']:>5.0f}% {row['torch_gflops']:>14.1f}")
    bound = optimizer_free_bound(8, 40 // 8 if args.quick else 100 // 8, repeats, flops,
                                 roof["gflops"])
    print(f"at 8 whales, Adam and the soft update hand-fused per leaf: "
          f"{bound['fused_adam_updates_per_s']:.1f} updates/s (x{bound['fused_ratio']:.2f}) = "
          f"{100 * bound['fused_roofline_frac']:.0f}% of the roofline")
    print(f"bound at 8 whales: the same scan with a plain SGD step and no target update "
          f"{bound['sgd_updates_per_s']:.1f} vs {bound['ddpg_updates_per_s']:.1f} updates/s "
          f"(x{bound['ratio']:.2f}) = {100 * bound['sgd_roofline_frac']:.0f}% of the roofline")
    load1 = os.getloadavg()
    out = {
        "benchmark": "ddpg_updates", "quick": args.quick, "repeats": repeats,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {"cpu_count": os.cpu_count(), "processor": platform.processor()
                    or platform.machine(), "platform": platform.platform(),
                    "jax": jax.__version__, "torch": torch.__version__,
                    "torch_threads_tried": torch_threads,
                    "loadavg_before": load0, "loadavg_after": load1,
                    "under_load": max(load0[0], load1[0]) > 0.5 * (os.cpu_count() or 1)},
        "update": {"batch": BATCH, "actor": [OBS, 300, 300, ACT],
                   "critic": [OBS, 600, "600(+3 action)", 1], "flops_per_update": flops},
        "roofline": {"matmul_size": mm, **roof},
        "rows": rows,
        "optimizer_free_bound": bound,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json_text(out, indent=2))
    print(f"load average before/after: {load0[0]:.1f}/{load1[0]:.1f}; wrote {args.out}")


if __name__ == "__main__":
    main()
