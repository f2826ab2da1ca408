"""woa_jax.experiment on a probe env with known answers (real WOA and real DDPG, in-process).

CountdownEnv gives reward 1 per step for `horizon` steps, so every quantity of the protocol
is known: a whale's fitness is its number of steps, a greedy validation episode's total
reward and steps equal the horizon.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from ddpg_jax.env_api import vmap_env
from ddpg_jax.probe_envs import CountdownEnv
from woa_jax import experiment
from woa_jax.experiment import config as C
from woa_jax.experiment import runstore, runtime
from woa_jax.experiment.hparams import search_space
from woa_jax.experiment.progress import RunProgress

H = 8  # probe episode length


ENV = CountdownEnv(horizon=H)  # one instance: jitted programs are cached per env


def probe_factory(track, max_steps, n, purpose):
    return vmap_env(ENV), ENV.default_params(max_steps=H)


SHARED_TRAINERS: dict = {}  # compiled once for the module (all tests use _cfg())
CURRENT: list = [None]


class CountingEngine(experiment.Engine):
    """Counts run_chunk calls and can request a stop (like SIGINT) after k of them."""

    def __init__(self, cfg, stop_after=None):
        super().__init__(cfg, env_factory=probe_factory)
        self._trainers = SHARED_TRAINERS
        self.chunks = 0
        self.stop_after = stop_after
        self.exp = None
        CURRENT[0] = self

    def on_chunk(self):
        self.chunks += 1
        if self.stop_after is not None and self.chunks >= self.stop_after:
            self.exp.stop_requested = True

    def trainer(self, n, max_batch):
        tr = super().trainer(n, max_batch)
        if getattr(tr, "_counted", False):
            return tr
        inner = tr.run_chunk

        def run_chunk(state):
            CURRENT[0].on_chunk()
            return inner(state)

        tr.run_chunk = run_chunk
        tr._counted = True
        return tr


def _cfg(**kw):
    base = dict(n_whales=2, n_iterations=2, episodes=3, max_steps=H, warmup_steps=8,
                chunk_steps=5, n_seeds=1, val_episodes=2, val_max_steps=H,
                actor_hidden=(8,), critic_hidden=(8, 8), buffer_size=512,
                checkpoint_every_s=0.0, progress=False)
    base.update(kw)
    return C.resolve("smoke", base)


def _run(cfg, run_dir, stop_after=None, resume=False):
    eng = CountingEngine(cfg, stop_after)
    exp = experiment.Experiment(cfg, run_dir=run_dir, engine=eng)
    eng.exp = exp
    exp.prepare(resume=resume)
    try:
        return exp.run(), eng.chunks
    except experiment.Interrupted:
        return None, eng.chunks


def _comparable(result):
    return {k: result[k] for k in ("search", "records", "final")}


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("full")
    result, chunks = _run(_cfg(), d)
    return d, result, chunks


def test_known_answers(full_run):
    d, result, _ = full_run
    recs = result["records"]
    assert len(recs) == 2 * 2 and result["search"]["n_evaluations"] == 4
    for r in recs:
        assert r["episodes"] == 3 and r["episode_steps"] == [H] * 3
        assert r["fitness"] == pytest.approx(3 * H)  # reward 1 per step
    for which in ("optimised", "reference"):
        v = result["final"][which]["runs"][0]["validation"]
        assert v["episode_reward"] == [H, H] and v["episode_steps"] == [H, H]
        assert v["mean_reward_per_step"] == [1.0, 1.0]
        drive = result["final"][which]["runs"][0]["train_track_drive"]  # one greedy episode
        assert drive["episode_reward"] == [H] and drive["episode_steps"] == [H]
    assert result["final"]["reference"]["hparams"]["batch_size"] == 64
    best = result["search"]["best_values"]
    assert result["final"]["optimised"]["hparams"]["batch_size"] == best["batch_size"]
    search_space("wide").bounds_check(best)
    for name in ("report.md", "table5.md", "table6.csv", "whales.json", "fig7_validation.png",
                 "config.toml", "result.json", "final/actors.msgpack",
                 "final/agents.agent.msgpack"):
        assert (d / name).stat().st_size > 0, name
    from ddpg_jax.checkpoint import load_agent

    agents = load_agent(d / "final" / "agents.agent.msgpack")  # optimised, then reference
    assert agents.hp.batch_size.tolist() == [best["batch_size"], 64]
    assert agents.config.actor_hidden == (8,)
    assert agents.env_options() == {}  # the default gearbox: nothing to record
    assert not list(d.glob("evals/*/state.msgpack"))  # finished trainings drop their state


def test_stop_and_resume_recomputes_nothing_and_is_bitwise_equal(full_run, tmp_path):
    _, ref, ref_chunks = full_run
    cfg = _cfg()
    # stop (as SIGINT does) in the middle of iteration 1's training
    res, first = _run(cfg, tmp_path, stop_after=7)
    assert res is None and 0 < first < ref_chunks
    assert list(tmp_path.glob("evals/*/state.msgpack")), "no mid-training checkpoint"
    assert len(list(tmp_path.glob("records/iter_*.json"))) == 1
    said = []
    orig = RunProgress.message
    RunProgress.message = lambda self, text: (said.append(text), orig(self, text))
    try:
        res, second = _run(cfg, tmp_path, resume=True)
    finally:
        RunProgress.message = orig
    assert "resuming the search at iteration 2 of 2: 2 of its 4 trainings are done" in said
    assert first + second == ref_chunks  # finished work reused, the rest done once
    assert json.dumps(_comparable(res)) == json.dumps(_comparable(ref))
    actors = (tmp_path / "final" / "actors.msgpack").read_bytes()
    assert actors == (full_run[0] / "final" / "actors.msgpack").read_bytes()


def test_resume_of_finished_run_trains_nothing(full_run):
    d, ref, _ = full_run
    res, chunks = _run(_cfg(), d, resume=True)
    assert chunks == 0
    assert json.dumps(_comparable(res)) == json.dumps(_comparable(ref))


def _no_nan(name):
    raise ValueError(f"not strict JSON: {name}")


def test_every_json_file_is_strict_and_reads_back_its_nan(full_run):
    """The first episode's losses (before any update) are NaN: written as null, a strict
    parser takes every file, and the records read back hold the NaN again."""
    d, result, _ = full_run
    assert any(math.isnan(x) for r in result["records"] for x in r["episode_critic_loss"])
    files = sorted(d.rglob("*.json"))
    assert len(files) >= 8
    for f in files:
        json.loads(f.read_text(), parse_constant=_no_nan)
    assert "null" in (d / "whales.json").read_text()


def test_a_run_dir_with_nan_fitness_reads_back_and_reports_as_before(full_run, tmp_path):
    """A NaN fitness (a diverged whale) and an iteration without a finite fitness (best so
    far -inf) go to disk as null and come back as NaN and -inf: the summaries, whales.csv
    and the report are those of the values in memory."""
    from woa_jax.experiment import records
    from woa_jax.experiment.reporting import report

    _, result, _ = full_run
    recs = [dict(r) for r in result["records"]]
    for r in recs[:2]:  # iteration 0: both whales diverged
        r["fitness"], r["status"] = float("nan"), "diverged"
    space = search_space("wide")
    summary = records.search_summary(None, recs, space)
    assert summary["iterations"][0]["best_so_far"] == -math.inf
    runstore.atomic_write_json(tmp_path / "records.json", recs)
    runstore.atomic_write_json(tmp_path / "search.json", summary)
    runstore.atomic_write_json(tmp_path / "final.json", result["final"])
    for f in ("records.json", "search.json", "final.json"):
        json.loads((tmp_path / f).read_text(), parse_constant=_no_nan)
    back = [records.record_from_json(r) for r in runstore.read_json(tmp_path / "records.json")]
    assert math.isnan(back[0]["fitness"]) and json.dumps(back) == json.dumps(recs)
    s_back = records.search_from_json(runstore.read_json(tmp_path / "search.json"))
    assert json.dumps(s_back) == json.dumps(summary)
    assert json.dumps(records.search_summary(None, back, space)) == json.dumps(summary)
    f_back = records.final_from_json(runstore.read_json(tmp_path / "final.json"))
    assert json.dumps(f_back) == json.dumps(result["final"])
    mem = {**result, "records": recs, "search": summary}
    disk = {**result, "records": back, "search": s_back, "final": f_back}
    for res, out in ((mem, tmp_path / "mem"), (disk, tmp_path / "disk")):
        out.mkdir()
        report.write_report(out, res)
    for name in ("whales.csv", "whales.json", "report.md", "table6.csv", "stats.json"):
        assert (tmp_path / "mem" / name).read_bytes() == (tmp_path / "disk" / name).read_bytes()
    assert ",nan,diverged," in (tmp_path / "disk" / "whales.csv").read_text()


def test_fitness_is_cached_by_key_and_values(tmp_path):
    import jax

    cfg = _cfg()
    eng = CountingEngine(cfg)
    exp = experiment.Experiment(cfg, run_dir=tmp_path, engine=eng)
    vals = {"actor_lr": np.array([1e-3, 1e-4]), "critic_lr": np.array([1e-3, 1e-3]),
            "gamma": np.array([0.9, 0.99]), "tau": np.array([1e-2, 1e-3]),
            "batch_size": np.array([16, 32], np.int32)}
    f1 = exp.fitness(jax.random.key(1), vals)
    n1 = eng.chunks
    f2 = exp.fitness(jax.random.key(1), vals)
    assert eng.chunks == n1 > 0 and np.array_equal(f1, f2)
    exp.fitness(jax.random.key(2), vals)  # another key is another training
    assert eng.chunks > n1


def test_a_training_that_will_compile_says_so_once(tmp_path):
    """The first chunk of a trainer not yet traced compiles silently for tens of seconds:
    the training says "compiling ..." first; the same trainer's next training does not."""
    import jax

    from woa_jax.experiment.training import Engine, Hooks, hparams, train_to_end

    cfg = _cfg()
    trainer = Engine(cfg, env_factory=probe_factory).trainer(2, 32)  # a fresh, untraced one
    vals = {"actor_lr": np.array([1e-3, 1e-4]), "critic_lr": np.array([1e-3, 1e-3]),
            "gamma": np.array([0.9, 0.99]), "tau": np.array([1e-2, 1e-3]),
            "batch_size": np.array([16, 32], np.int32)}
    said: list[str] = []
    keys = jax.random.key_data(jax.random.split(jax.random.key(0), 2))
    for i in range(2):
        train_to_end(trainer, keys, hparams(vals), tmp_path / str(i), cfg, keep_state=False,
                     hooks=Hooks(message=said.append), what="search_s")
    assert [m for m in said if m.startswith("compiling")] == [said[0]]
    assert said[0].startswith("compiling the search training program")


def test_local_executor_runs_a_plain_job_and_reports_to_hooks(tmp_path):
    """An executor needs no Experiment: a Job in, results out; progress and time to hooks."""
    import jax

    from woa_jax.experiment.executors import Job, LocalExecutor
    from woa_jax.experiment.training import Hooks

    cfg = _cfg()
    vals = {"actor_lr": np.array([1e-3, 1e-4]), "critic_lr": np.array([1e-3, 1e-3]),
            "gamma": np.array([0.9, 0.99]), "tau": np.array([1e-2, 1e-3]),
            "batch_size": np.array([16, 32], np.int32)}
    seen: dict = {"progress": [], "spent": []}
    hooks = Hooks(progress=seen["progress"].append, spent=seen["spent"].append)
    job = Job(cfg=cfg, key=jax.random.key(1), values=vals, max_batch=512,
              work_dir=tmp_path / "job")
    res = LocalExecutor(CountingEngine(cfg)).run(job, hooks)
    assert res["fitness"] == pytest.approx([3 * H, 3 * H])
    assert (tmp_path / "job" / "results.npz").exists()
    assert seen["progress"][-1].tolist() == [1.0, 1.0] and sum(seen["spent"]) > 0
    exp = experiment.Experiment(cfg, run_dir=tmp_path / "exp", engine=CountingEngine(cfg))
    assert np.array_equal(exp.fitness(jax.random.key(1), vals), res["fitness"])


@pytest.mark.filterwarnings("ignore::woa_jax.BoundWarning")
def test_ready_made_fitness_with_optimize(tmp_path):
    from woa_jax import optimize

    cfg = _cfg()
    fit = experiment.make_ddpg_fitness(cfg, tmp_path, engine=CountingEngine(cfg))
    res = optimize(fit, search_space("wide"), n_whales=2, n_iterations=1, seed=3,
                   backend="host", fitness_with_key=True)
    assert res.n_evaluations == 2 and res.best_fitness == pytest.approx(3 * H)


def test_run_dir_checks(full_run, tmp_path):
    d = full_run[0]
    with pytest.raises(C.ConfigError, match="'run_dir'.*not empty.*--resume"):
        runstore.prepare_run_dir(d, _cfg(), resume=False)
    with pytest.raises(C.ConfigError, match=r"differs.*in seed \(seed: stored 0, now 5\)"):
        runstore.prepare_run_dir(d, runtime.resolve(_cfg(seed=5)), resume=True)
    with pytest.raises(C.ConfigError, match="'resume'.*holds no config.toml"):
        runstore.prepare_run_dir(tmp_path / "empty", _cfg(), resume=True)
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(C.ConfigError, match="'run_dir': cannot write"):
                runstore.prepare_run_dir(ro / "run", _cfg(), resume=False)
        finally:
            ro.chmod(0o700)


def test_resume_is_refused_when_a_resolved_runtime_choice_differs(full_run):
    d = full_run[0]
    stored = C.load_toml(d / "config.toml")
    here = runtime.resolve(_cfg())
    assert stored["platform"] == here.platform and stored["lane_group"] == here.lane_group != 0
    assert stored["deterministic"] == here.deterministic
    runstore.prepare_run_dir(d, here, resume=True)  # the same runtime resumes
    for key, other in (("lane_group", -1), ("platform", "gpu"),
                       ("deterministic", not here.deterministic)):
        with pytest.raises(C.ConfigError, match=rf"'resume'.* in {key} \({key}: stored"):
            runstore.prepare_run_dir(d, here.replace(**{key: other}), resume=True)
    # how a TORCS step is called, and the compile cache, change no result
    runstore.prepare_run_dir(d, here.replace(compile_cache="/elsewhere"), resume=True)
    # a config stored before issue 15 (no platform, no deterministic, lane_group 0 = auto)
    # resumes on the platform that resumes it, as it did
    old = {k: v for k, v in stored.items() if k not in ("platform", "deterministic")}
    assert C.diff({**old, "lane_group": 0}, here.to_dict()) == []
    assert runtime.resolve(here) == here


def test_engine_passes_random_start_per_purpose():
    calls = []

    def factory(track, max_steps, n, purpose, **kw):
        calls.append((track, max_steps, n, purpose, kw))
        return probe_factory(track, max_steps, n, purpose)

    cfg = _cfg(val_random_start=True, train_track="aalborg", val_track="alpine-1")
    eng = experiment.Engine(cfg, env_factory=factory)
    eng._env(eng.env_factory, cfg.train_track, cfg.max_steps, 2, "train")
    eng._env(eng.val_env_factory, cfg.val_track, cfg.val_max_steps, 2, "validate")
    eng._env(eng.val_env_factory, cfg.train_track, cfg.val_max_steps, 2, "drive")
    assert calls == [("aalborg", H, 2, "train", {}),
                     ("alpine-1", H, 2, "validate", {"random_start": True}),
                     ("aalborg", H, 2, "drive", {})]  # from the start line, always
    calls.clear()
    ref = experiment.Engine(cfg.replace(episode_rules="reference"), env_factory=factory)
    ref._env(ref.env_factory, cfg.train_track, cfg.max_steps, 2, "train")
    ref._env(ref.val_env_factory, cfg.train_track, cfg.val_max_steps, 2, "drive")
    assert [c[4] for c in calls] == [{"rules": "reference"}, {}]  # the drive: paper rules
    calls.clear()
    gear = experiment.Engine(cfg.replace(gear_down_margin_kmh=3.0), env_factory=factory)
    for purpose in ("train", "validate", "drive"):
        gear._env(gear.env_factory, cfg.train_track, cfg.max_steps, 2, purpose)
    assert [c[4].get("gear_down_margin_kmh") for c in calls] == [3.0, 3.0, 3.0]
    calls.clear()
    dyn = experiment.Engine(cfg.replace(jax_car="dynamic"), env_factory=factory)
    for purpose in ("train", "validate", "drive"):
        dyn._env(dyn.env_factory, cfg.train_track, cfg.max_steps, 2, purpose)
    assert [c[4].get("dynamic") for c in calls] == [True, True, True]
    calls.clear()
    walled = experiment.Engine(cfg.replace(walls=True), env_factory=factory)
    for purpose in ("train", "validate", "drive"):
        walled._env(walled.env_factory, cfg.train_track, cfg.max_steps, 2, purpose)
    assert [c[4].get("walls") for c in calls] == [True, True, True]
    calls.clear()
    fly = experiment.Engine(cfg.replace(start_speed_kmh=150.0, val_random_start=False),
                            env_factory=factory)
    fly._env(fly.env_factory, cfg.train_track, cfg.max_steps, 2, "train")
    fly._env(fly.val_env_factory, cfg.val_track, cfg.val_max_steps, 2, "validate")
    assert calls == [("aalborg", H, 2, "train", {"random_start": True,
                                                 "start_speed_kmh": 150.0, "n_starts": 1024}),
                     ("alpine-1", H, 2, "validate", {})]


@pytest.mark.parametrize("name", ["random", "pso", "tpe", "cma_es"])
def test_pipeline_with_each_baseline_optimizer(full_run, tmp_path, name):
    """--optimizer: the same budget, iteration 0 shared with WOA's run, stop and resume."""
    _, woa_result, _ = full_run
    cfg = _cfg(optimizer=name, n_iterations=3)
    ref, _ = _run(cfg, tmp_path / "ref")
    recs = ref["records"]
    assert len(recs) == 2 * 3 and ref["search"]["n_evaluations"] == 6
    first = [r["hparams"] for r in recs if r["iteration"] == 0]
    assert first == [r["hparams"] for r in woa_result["records"] if r["iteration"] == 0]
    assert "# " + name.upper() + "-tuned DDPG" in (tmp_path / "ref" / "report.md").read_text()
    res, _ = _run(cfg, tmp_path / "cut", stop_after=9)  # stopped inside iteration 1 or 2
    assert res is None
    res, _ = _run(cfg, tmp_path / "cut", resume=True)
    assert json.dumps(_comparable(res)) == json.dumps(_comparable(ref))


def test_the_torcs_factory_drops_the_jax_cars_own_options(monkeypatch):
    from woa_jax.experiment import backends

    got = {}
    monkeypatch.setattr(backends.torcs_bridge, "make_batch_env",
                        lambda **kw: got.update(kw) or ("benv", "params"))
    assert backends.torcs_env("aalborg", 100, 2, "validate", dynamic=True, tyre_slip=True,
                              walls=True, gear_down_margin_kmh=3.0,
                              rules="paper") == ("benv", "params")
    assert got == {"track": "aalborg", "max_steps": 100, "n": 2, "purpose": "validate",
                   "gear_down_margin_kmh": 3.0, "rules": "paper", "step_mode": None}
    # the run's resolved step mode reaches the bridge as an argument (no environment read)
    cfg = runtime.resolve(_cfg(backend="torcs", validate_backend="torcs",
                               torcs_step_mode="io_callback"))
    assert cfg.torcs_step_mode == "io_callback"
    backends.factory_for(cfg, "torcs")("aalborg", 100, 2, "train")
    assert got["step_mode"] == "io_callback" and got["purpose"] == "train"
    assert backends.factory_for(cfg, "jaxsim") is backends.jaxsim_env
