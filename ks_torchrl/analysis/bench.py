"""Throughput measurements (``make bench``, ``ks-torchrl bench ... --json``).

Speed is measured here and reported, never asserted in tests. Each figure is the best of a
few repeats of a timed loop after a warm-up, so one-off start-up costs are excluded.
"""
from __future__ import annotations

import platform
import time

import numpy as np
import torch

from ..agents.apg import APG
from ..agents.ddpg import make_actor_critic, make_collector, make_exploration
from ..agents.mhe import MovingHorizonEstimator
from ..agents.mpc import MPC
from ..agents.networks import make_actor_net, make_critic
from ..agents.shac import SHAC, make_value
from ..envs import KuramotoSivashinskyEnv
from ..envs.make import make_env
from ..envs.systems import get_system
from ..pipeline.config import load_config
from ..pipeline.train import Trainer
from ..plant import Plant, closed_loop
from ..solver import GaussianActuators, PointSensors, ks_solver
from . import peers
from .timing import best_rate as _best_rate


def numpy_sirk3_steps_per_s(n_steps: int = 200, L: float = 22.0, N: int = 64, dt: float = 0.05) -> float:
    """A straightforward single-trajectory NumPy implementation of the same RK3 scheme (baseline)."""
    q = 2 * np.pi / L * np.arange(N // 2 + 1)
    lam = q**2 - q**4
    p = -0.5j * q
    p[-1] = 0.0
    rng = np.random.default_rng(0)
    v = rng.standard_normal(N) * 0.1
    v -= v.mean()

    def nonlinear(v_hat):
        return p * np.fft.rfft(np.fft.irfft(v_hat, n=N) ** 2)

    def run():
        v_hat = np.fft.rfft(v)
        for _ in range(n_steps):
            u1 = (v_hat * (1 + dt / 6 * lam) + dt / 3 * nonlinear(v_hat)) / (1 - dt / 6 * lam)
            u2 = (v_hat * (1 + dt / 4 * lam) + dt / 2 * nonlinear(u1)) / (1 - dt / 4 * lam)
            v_hat = (v_hat * (1 + dt / 2 * lam) + dt * nonlinear(u2)) / (1 - dt / 2 * lam)
        return v_hat

    return _best_rate(run, n_steps)


#: Solver configurations of ``bench solver``: (backend, compile).
SOLVER_CONFIGS = (("fft", False), ("dense", False), ("dense", True))


def solver_throughput(batches=(1, 16, 256, 4096), dtypes=("float64", "float32"),
                      devices=None, scheme: str = "sirk3", configs=SOLVER_CONFIGS, n_steps: int = 20,
                      with_peers: bool = True) -> list[dict]:
    """Env-solver-steps per second (batch size x steps / s) of :class:`SpectralSolver` for each
    backend (FFT, dense matrices; eager or compiled), against a NumPy single-trajectory loop.

    Each call advances ``n_steps`` steps with a held forcing, as the env does over its control
    intervals (the compiled path runs them as one block: ``compile_steps`` is 20).
    """
    devices = devices or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    baseline = numpy_sirk3_steps_per_s()
    rows = []
    for device in devices:
        for dtype_name in dtypes:
            dtype = getattr(torch, dtype_name)
            for backend, compiled in configs:
                solver = ks_solver(scheme=scheme, dtype=dtype, device=device, backend=backend, compile=compiled)
                for batch in batches:
                    v = 0.1 * torch.randn(batch, 64, dtype=dtype, device=device)
                    g = 0.1 * torch.randn(batch, 64, dtype=dtype, device=device)

                    def run():
                        solver.advance(v, n_steps, g)
                        if device == "cuda":
                            torch.cuda.synchronize()

                    rate = _best_rate(run, batch * n_steps)
                    rows.append({"batch": batch, "dtype": dtype_name, "device": device, "scheme": scheme,
                                 "backend": backend, "compile": compiled, "steps_per_s": rate,
                                 "baseline_steps_per_s": baseline, "speedup_vs_numpy": rate / baseline})
    if with_peers and "float64" in dtypes and "cpu" in devices:
        for r in peer_solver_rows(batches):
            rows.append({**r, "baseline_steps_per_s": baseline, "speedup_vs_numpy": r["steps_per_s"] / baseline})
    return rows


def peer_solver_rows(batches=(1, 16, 256, 4096)) -> list[dict]:
    """exponax's solver rows beside the project's, where it is importable (``pip install .[peers]``)."""
    if not peers.available():
        return []
    return [{"batch": r["batch"], "dtype": "float64", "device": "cpu", "scheme": "etdrk2", "backend": peers.PEER,
             "compile": True, "steps_per_s": r["steps_per_s"]} for r in peers.solver_rows(batches)]


#: The configurations of ``bench gradient``: the solver's options, by name.
GRADIENT_CONFIGS = {
    "fft+autograd": {"backend": "fft", "gradient": "autograd"},
    "fft+adjoint": {"backend": "fft", "gradient": "adjoint"},
    "dense+adjoint, compiled": {"backend": "dense", "compile": True, "gradient": "adjoint", "compile_gradient": True},
}


def gradient_throughput(batches=(1, 16, 64, 128, 256), modes=("actions", "policy"), configs=None,
                        control_steps: int = 80, recipe: str = "E1", dtype: str = "float64",
                        with_peers: bool = True) -> list[dict]:
    """Forward and forward+backward solver-steps/s (``B x K x control_interval / s``) through
    :func:`~ks_torchrl.plant.closed_loop`: ``K = control_steps`` control steps of the KS plant
    (L = 22, N = 64, dt = 0.05, 5 solver steps each, 4 actuators), loss the mean log RMS
    distance to a target over the control steps, differentiated with respect to the actions
    ``(B, K, 4)`` (``mode="actions"``) or to the weights of ``recipe``'s actor in the loop
    (``mode="policy"``). Beside them, where exponax is importable, the same actions workload
    under ``jax.grad`` (:func:`~ks_torchrl.analysis.peers.gradient_rows`), in the same run.
    """
    cfg = load_config(recipe)
    configs = configs or GRADIENT_CONFIGS
    torch_dtype = getattr(torch, dtype)
    with_peers = with_peers and peers.available() and "actions" in modes and dtype == "float64"
    frames = cfg.env.frame_stack
    loops = {}
    for name, options in configs.items():
        solver = ks_solver(dtype=torch_dtype, **options)
        plant = Plant(solver, GaussianActuators(solver.grid), PointSensors(solver.grid),
                      target=torch.zeros(64, dtype=torch_dtype))
        actor = make_actor_net(plant.n_sensors * frames, plant.n_actuators, tuple(cfg.network.actor_hidden),
                               tuple(cfg.network.actor_activations), plant.action_bound)
        loops[name] = (plant, actor)
    rows = []
    # batch by batch, the peer right after the project's configurations: the machine's drift
    # between the figures that are compared stays small
    for batch in batches:
        peer = None
        for name, (plant, actor) in loops.items():
            for mode in modes:
                gen = torch.Generator().manual_seed(batch)
                v0 = 0.5 * torch.randn(batch, 64, dtype=torch_dtype, generator=gen)
                v0 = v0 - v0.mean(-1, keepdim=True)
                actions = (0.3 * torch.randn(batch, control_steps, 4, dtype=torch_dtype, generator=gen)).requires_grad_()
                loop = ({"actions": actions} if mode == "actions" else {"policy": actor, "frames": frames})

                def fwd(plant=plant, v0=v0, loop=loop):
                    closed_loop(plant, v0, control_steps, **loop)

                def fwd_bwd(plant=plant, v0=v0, loop=loop):
                    d = closed_loop(plant, v0, control_steps, grad=True, **loop).distances[:, 1:]
                    d.log().mean().backward()

                units = batch * control_steps * plant.control_interval
                rows.append({"batch": batch, "backend": name, "dtype": dtype, "mode": mode,
                             "fwd_steps_per_s": _best_rate(fwd, units, min_time=0.3),
                             "fwd_bwd_steps_per_s": _best_rate(fwd_bwd, units, min_time=0.3)})
        if with_peers:
            (r,) = peers.gradient_rows((batch,), control_steps)
            peer = {"batch": batch, "backend": peers.PEER, "dtype": dtype, "mode": "actions",
                    "fwd_steps_per_s": r["fwd_steps_per_s"], "fwd_bwd_steps_per_s": r["fwd_bwd_steps_per_s"]}
            rows.append(peer)
        for r in rows:
            if r["batch"] == batch:
                r["fwd_bwd_vs_peer"] = (r["fwd_bwd_steps_per_s"] / peer["fwd_bwd_steps_per_s"]
                                        if peer is not None and r["mode"] == "actions" else None)
    return rows


def format_gradient(rows: list[dict]) -> str:
    return table([{**r, "vs": "-" if r["fwd_bwd_vs_peer"] is None else f"{r['fwd_bwd_vs_peer']:.2f}x"} for r in rows],
                 [("mode", "mode", ""), ("backend", "backend", ""), ("batch", "batch", "d"),
                  ("fwd steps/s", "fwd_steps_per_s", ".3e"), ("fwd+bwd steps/s", "fwd_bwd_steps_per_s", ".3e"),
                  ("fwd+bwd / exponax", "vs", "")])


#: The gradient paths of ``bench stages``: before the adjoint, and the recipes' default.
STAGE_PATHS = {"autograd": {"gradient": "autograd", "compile_gradient": False},
               "adjoint, compiled": {"gradient": "adjoint", "compile_gradient": True}}


def stage_times(paths=None, repeats: int = 3) -> list[dict]:
    """Seconds per iteration of each model-based stage, on each gradient path, side by side:
    an APG iteration of the E1 and E3 recipes (``apg.batch`` starts over ``apg.horizon`` with the
    recipe's actor in the loop), an iteration of the open-loop optimiser over 128 starts and
    20 time units (``ks-torchrl optimal``), and one MPC control step of the DAgger teacher's
    settings (``distill.mpc_iters`` iterations over ``distill.mpc_horizon``) for 128 starts, a
    SHAC iteration of the E1 recipe (``shac.*``), and a moving-horizon estimator's update for 128
    starts with its window full (the output-feedback reference's estimator, beside its MPC step).
    ``stage_s`` is the stage's iterations at the recipe's settings times that figure (the APG
    stage's validations and the MPC's first plan not included). The first call (compilation) is
    left out."""
    paths = paths or STAGE_PATHS
    rows = []
    for name, options in paths.items():
        work = []
        for recipe in ("E1", "E3"):
            cfg = load_config(recipe)
            plant = make_env(cfg, batch=1, train=False).base_env.plant
            actor = make_actor_net(plant.n_sensors * cfg.env.frame_stack, plant.n_actuators,
                                   tuple(cfg.network.actor_hidden), tuple(cfg.network.actor_activations),
                                   plant.action_bound, center=plant.target_readings(cfg.env.frame_stack))
            apg = APG(plant, actor, horizon=cfg.apg.horizon, frames=cfg.env.frame_stack, objective=cfg.apg.objective,
                      lr=1e-6)
            starts = _bank_starts(cfg, cfg.apg.batch)
            work.append((f"APG iteration, {recipe}", plant, lambda apg=apg, starts=starts: apg.step(starts),
                         cfg.apg.iterations))
        cfg = load_config("E1")
        env = make_env(cfg, batch=1, train=False)
        plant = env.base_env.plant
        actor = make_actor_net(plant.n_sensors * cfg.env.frame_stack, plant.n_actuators, tuple(cfg.network.actor_hidden),
                               tuple(cfg.network.actor_activations), plant.action_bound,
                               center=plant.target_readings(cfg.env.frame_stack))
        critic = make_critic(plant.n_sensors * cfg.env.frame_stack + plant.grid_size, plant.n_actuators,
                             tuple(cfg.network.critic_hidden), tuple(cfg.network.critic_activations),
                             in_keys=["observation", "state"])
        s = cfg.shac
        shac = SHAC(plant, actor, make_value(critic, actor, "observation"), lambda n, cfg=cfg: _bank_starts(cfg, n),
                    reward=env.base_env.reward_fn, horizon=s.horizon, batch=s.batch, frames=cfg.env.frame_stack,
                    actor_lr=1e-6, value_updates=s.value_updates, value_batch=s.value_batch)
        work.append(("SHAC iteration, E1 (shac.* defaults)", plant, shac.step, s.iterations))
        mhe = MovingHorizonEstimator(plant, window=5.0, iters=30, candidates=_bank_starts(cfg, 256))
        v = _bank_starts(cfg, 128)
        zero = torch.zeros(128, plant.n_actuators, dtype=plant.dtype)
        mhe.update(plant.observe(v))
        for _ in range(mhe.window + 1):   # the window full: the estimator's steady cost
            v = plant.step(v, zero)
            mhe.update(plant.observe(v), zero)

        def mhe_update(mhe=mhe, plant=plant, zero=zero, state=[v]):
            state[0] = plant.step(state[0], zero)
            mhe.update(plant.observe(state[0]), zero)

        work.append(("MHE update (window 5, 30 iterations), 128 starts", plant, mhe_update, 100))
        cfg = load_config("E1")
        plant = make_env(cfg, batch=1, train=False).base_env.plant
        starts = _bank_starts(cfg, 128)
        theta = torch.zeros(128, int(20.0 / plant.control_dt + 0.5), plant.n_actuators, dtype=plant.dtype,
                            requires_grad=True)

        def optimiser_iteration(plant=plant, starts=starts, theta=theta):
            d = closed_loop(plant, starts, theta.shape[1], actions=plant.action_bound * torch.tanh(theta),
                            grad=True).distances[:, 1:]
            d.log().mean().backward()

        work.append(("optimiser iteration, 128 starts", plant, optimiser_iteration, 400))
        mpc = MPC(plant, horizon=cfg.distill.mpc_horizon, iters=cfg.distill.mpc_iters, first_iters=1)
        mpc.act(starts)
        work.append(("MPC control step, 128 starts", plant, lambda mpc=mpc, starts=starts: mpc.act(starts), 400))
        for stage, plant, fn, iterations in work:
            for key, value in options.items():
                setattr(plant.solver, key, value)
            plant.solver._adjoint = None
            fn()   # warm-up: compilation
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            per = float(np.median(times))
            rows.append({"stage": stage, "path": name, "seconds_per_iteration": per, "iterations": iterations,
                         "stage_s": per * iterations})
    return rows


def _bank_starts(cfg, n: int) -> torch.Tensor:
    return get_system(cfg.env.system).initial_bank(1, cfg.env.scheme).sample(
        n, torch.Generator().manual_seed(0))


def format_stages(rows: list[dict]) -> str:
    return table(rows, [("stage", "stage", ""), ("path", "path", ""), ("s/iteration", "seconds_per_iteration", ".3f"),
                        ("iterations", "iterations", "d"), ("stage s", "stage_s", ".0f")])


def table(rows: list[dict], columns) -> str:
    """Text table of ``rows``; ``columns`` is a list of ``(header, key, format)``."""
    widths = [max(len(h), 10) for h, _, _ in columns]
    lines = [" ".join(f"{h:>{w}}" for (h, _, _), w in zip(columns, widths))]
    for r in rows:
        lines.append(" ".join(f"{format(r[k], f):>{w}}" for (_, k, f), w in zip(columns, widths)))
    return "\n".join(lines)


def machine() -> dict:
    return {"machine": platform.machine(), "processor": platform.processor() or platform.machine(),
            "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def format_solver(rows: list[dict]) -> str:
    return table(rows, [("device", "device", ""), ("dtype", "dtype", ""), ("backend", "backend", ""),
                        ("compile", "compile", ""), ("batch", "batch", "d"), ("steps/s", "steps_per_s", ".3e"),
                        ("numpy 1-traj", "baseline_steps_per_s", ".3e"),
                        ("ratio", "speedup_vs_numpy", ".1f")])


SUITES = {"solver": (solver_throughput, format_solver), "gradient": (gradient_throughput, format_gradient)}


def env_throughput(batches=(1, 16, 256), n_steps: int = 50, include_state=(False, True)) -> list[dict]:
    """``env.rollout`` frames/s (plants x control steps / s) against the raw solver doing the same work.

    The raw figure runs ``solver.advance`` for ``control_interval`` steps per action with the
    same actuator forcing, so ``overhead = env_time / solver_time`` is the cost of EnvBase and
    the TensorDicts. ``include_state=False`` is the env as the policy uses it (sensor observations
    only); ``True`` also emits the full state and its Fourier amplitudes every step.
    """

    rows = []
    for batch, with_state in [(b, w) for w in include_state for b in batches]:
        env = KuramotoSivashinskyEnv(batch_size=(batch,), horizon=10**9, include_state=with_state)
        env.set_seed(0)
        env.reset()
        actions = 0.5 * (2 * torch.rand(n_steps, batch, 4) - 1)

        def env_run():
            env.rollout(n_steps, break_when_any_done=False, auto_reset=False,
                        tensordict=env.reset())

        state = env.state

        def solver_run():
            v = state
            for t in range(n_steps):
                v = env.plant.step(v, actions[t])

        env_fps = _best_rate(env_run, batch * n_steps, min_time=0.6)
        solver_fps = _best_rate(solver_run, batch * n_steps, min_time=0.6)
        rows.append({"batch": batch, "include_state": with_state, "control_interval": env.control_interval,
                     "env_frames_per_s": env_fps, "solver_frames_per_s": solver_fps,
                     "env_over_solver_time": solver_fps / env_fps})
    return rows


def format_env(rows: list[dict]) -> str:
    return table(rows, [("batch", "batch", "d"), ("state", "include_state", ""),
                        ("env frames/s", "env_frames_per_s", ".3e"), ("solver frames/s", "solver_frames_per_s", ".3e"),
                        ("env/solver time", "env_over_solver_time", ".2f")])


SUITES["env"] = (env_throughput, format_env)


def plain_ddpg_updates_per_s(cfg=None, buffer_size: int = 20000) -> float:
    """The same DDPG update in plain torch, the reference: the recipe's actor and critic modules
    (``nn.Module`` bodies of the TorchRL modules the trainer builds, target centring included),
    its batch and input sizes, uniform replay from preallocated tensors, one Adam, foreach soft
    update. No TensorDict, no loss module, no prioritized sampling."""
    import copy


    cfg = cfg if cfg is not None else load_config("E2")
    torch.manual_seed(0)
    env = make_env(cfg, batch=1)
    actor_module, critic_module = make_actor_critic(cfg, env)
    actor, critic = actor_module.module, critic_module.module        # the nn.Modules inside
    n_obs = env.observation_spec[cfg.network.actor_key].shape[-1]
    n_critic = sum(env.observation_spec[k].shape[-1] for k in cfg.network.critic_keys)
    batch, gamma_n = cfg.optim.batch_size, cfg.loss.gamma ** cfg.loss.n_steps
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    for p in list(actor_t.parameters()) + list(critic_t.parameters()):
        p.requires_grad_(False)
    opt = torch.optim.Adam([{"params": actor.parameters(), "lr": cfg.optim.actor_lr},
                            {"params": critic.parameters(), "lr": cfg.optim.critic_lr}], fused=True)
    obs, crit_in, act = torch.randn(buffer_size, n_obs), torch.randn(buffer_size, n_critic), 0.5 * torch.rand(buffer_size, 4)
    rew, nxt, nxt_crit = -torch.rand(buffer_size, 1), torch.randn(buffer_size, n_obs), torch.randn(buffer_size, n_critic)
    done = torch.zeros(buffer_size, 1)
    params, targets = list(actor.parameters()) + list(critic.parameters()), \
        list(actor_t.parameters()) + list(critic_t.parameters())
    critic_params = list(critic.parameters())

    def update():
        idx = torch.randint(0, buffer_size, (batch,))
        o, c, a, r, o2, c2, d = obs[idx], crit_in[idx], act[idx], rew[idx], nxt[idx], nxt_crit[idx], done[idx]
        with torch.no_grad():
            y = r + gamma_n * (1 - d) * critic_t(c2, actor_t(o2))
        critic_loss = (critic(c, a) - y).pow(2).mean()
        for p in critic_params:
            p.requires_grad_(False)
        actor_loss = -critic(c, actor(o)).mean()
        for p in critic_params:
            p.requires_grad_(True)
        opt.zero_grad(set_to_none=True)
        (critic_loss + actor_loss).backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
        opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(targets, params, cfg.loss.tau)

    return _best_rate(update, 1, min_time=1.5)


def train_throughput(recipes=("E2", "paper"), compile_modes=(False, True)) -> list[dict]:
    """Gradient updates/s of the trainer's update (prioritized sample, DDPGLoss, backward, clip,
    Adam, priority update, soft update) for each recipe's networks and batch, eager and compiled,
    against the plain-torch loop of the same networks (:func:`plain_ddpg_updates_per_s`), and env
    frames/s of its collection."""
    import tempfile

    rows = []
    for recipe in recipes:
        plain = plain_ddpg_updates_per_s(load_config(recipe))
        for compiled in compile_modes:
            cfg = load_config(recipe, [f"compile={str(compiled).lower()}", "logger.backend=none",
                                       "optim.updates_per_batch=1", "collector.frames_per_batch=1600",
                                       "collector.total_frames=3200"])
            with tempfile.TemporaryDirectory() as tmp:
                trainer = Trainer(cfg, tmp)
                collector = make_collector(cfg, trainer.env, trainer.explorer, total_frames=3200)
                t0 = time.perf_counter()
                frames = 0
                for batch in collector:
                    stored = batch if trainer.n_step is None else trainer.n_step(batch)   # as the trainer stores it
                    trainer.buffer.extend(stored.reshape(-1).select(*trainer.stored_keys))
                    frames += batch.numel()
                collect_fps = frames / (time.perf_counter() - t0)
                collector.shutdown()
                for _ in range(20 if not compiled else 60):  # warm-up (compilation)
                    trainer.update()
                rate = _best_rate(trainer.update, 1, min_time=1.5)
            rows.append({"recipe": recipe, "compile": compiled, "updates_per_s": rate, "plain_updates_per_s": plain,
                         "torchrl_over_plain_time": plain / rate, "collect_frames_per_s": collect_fps,
                         "batch_size": cfg.optim.batch_size})
    return rows


def format_train(rows: list[dict]) -> str:
    return table(rows, [("recipe", "recipe", ""), ("compile", "compile", ""), ("updates/s", "updates_per_s", ".1f"),
                        ("plain updates/s", "plain_updates_per_s", ".1f"),
                        ("torchrl/plain time", "torchrl_over_plain_time", ".2f"),
                        ("collect frames/s", "collect_frames_per_s", ".0f")])


SUITES["train"] = (train_throughput, format_train)


def _default_batches(device: str) -> tuple:
    top = 65536 if device.startswith("cuda") else 4096
    return tuple(b for b in (1, 4, 16, 64, 256, 1024, 4096, 16384, 65536) if b <= top)


def env_scaling(batches=None, device: str | None = None, n_steps: int = 20) -> list[dict]:
    """Env frames/s (plants x control steps / s, sensor observations only) against batch size."""

    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    rows = []
    for batch in batches or _default_batches(device):
        env = KuramotoSivashinskyEnv(batch_size=(batch,), horizon=10**9, include_state=False, device=device)
        env.set_seed(0)

        def run():
            env.rollout(n_steps, break_when_any_done=False, auto_reset=False, tensordict=env.reset())
            if device.startswith("cuda"):
                torch.cuda.synchronize()

        rows.append({"device": device, "batch": batch, "env_frames_per_s": _best_rate(run, batch * n_steps, 0.5, 2)})
    return rows


def collector_scaling(workers=(0, 1, 2), num_envs: int = 16, n_batches: int = 20) -> list[dict]:
    """Collection frames/s of the training pipeline's collector (actor + OU noise, recipe E2) against
    the number of env processes: 0 is TorchRL's ``Collector`` in this process, W > 0 its
    ``MultiSyncCollector`` with W workers of ``num_envs / W`` plants each."""

    rows = []
    for w in workers:
        cfg = load_config("E2", [f"collector.num_workers={w}", "exploration.param_noise=false",
                                 f"env.num_envs={num_envs}", f"collector.frames_per_batch={num_envs * 10}"])
        env = make_env(cfg, batch=num_envs // w if w else None)
        actor, _ = make_actor_critic(cfg, env)
        fpb = cfg.collector.frames_per_batch
        collector = make_collector(cfg, env, make_exploration(cfg, actor, env), total_frames=fpb * (n_batches + 3))
        it = iter(collector)
        for _ in range(3):                      # warm-up: process start, first resets
            next(it)
        t0 = time.perf_counter()
        for _ in range(n_batches):
            next(it)
        rate = fpb * n_batches / (time.perf_counter() - t0)
        collector.shutdown()
        rows.append({"workers": w, "collector": "MultiSyncCollector" if w else "Collector",
                     "plants": num_envs, "frames_per_s": rate})
    base = rows[0]["frames_per_s"]
    for r in rows:
        r["speedup"] = r["frames_per_s"] / base
    return rows


def scaling() -> dict:
    return {"env": env_scaling(), "collector": collector_scaling()}


def format_scaling(result: dict) -> str:
    env = table(result["env"], [("device", "device", ""), ("batch", "batch", "d"),
                                ("env frames/s", "env_frames_per_s", ".3e")])
    col = table(result["collector"], [("workers", "workers", "d"), ("collector", "collector", ""),
                                      ("plants", "plants", "d"), ("frames/s", "frames_per_s", ".0f"),
                                      ("speedup", "speedup", ".2f")])
    return env + "\n\n" + col


SUITES["scaling"] = (scaling, format_scaling)
SUITES["stages"] = (stage_times, format_stages)
