"""The recurrent actor (network.memory=gru): centred on the target with its memory, reset at an
episode's start, rebuilt from its policy file, read by the DDPG loss from the stored memory, and
carried across SHAC's windows."""
import pytest
import torch

from ks_torchrl.agents.ddpg import make_actor_critic
from ks_torchrl.agents.losses import make_loss, stored_keys
from ks_torchrl.agents.networks import MemoryActor
from ks_torchrl.envs import FixedState, StateList, make_env
from ks_torchrl.pipeline.config import RecipeError, load_config

MEMORY = ["network.memory=gru", "network.memory_size=16", "env.frame_stack=1", "logger.backend=none",
          "env.compile_gradient=false"]   # eager: the compilation is tested in solver/


def _cfg(*extra):
    return load_config("E2_sensors", [*MEMORY, *extra])


def _shake(actor):
    """Weights of a trained size: the memory moves with the readings (the default init is small)."""
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return actor


@torch.no_grad()   # the env's steps without the gradient path's compilation
def test_the_target_stays_an_exact_equilibrium_with_the_memory_at_rest():
    torch.manual_seed(0)
    cfg = _cfg("network.center_actor=true")
    target = make_env(cfg, batch=1).base_env.target.clone()
    env = make_env(cfg, batch=2, train=False, include_state=True, divergence_threshold=1e6, initial=FixedState(target))
    actor, _ = make_actor_critic(cfg, env)
    assert isinstance(actor, MemoryActor) and actor.in_keys == ["observation", "recurrent_state", "is_init"]
    _shake(actor)
    traj = env.rollout(40, actor)
    assert traj["action"].abs().max() == 0 and traj["next", "recurrent_state"].abs().max() == 0
    assert traj["next", "distance"].max() < 1e-6
    # off the target the memory moves and acts
    env.base_env.initial = FixedState(target + 0.1 * torch.randn(target.shape, dtype=target.dtype))
    traj = env.rollout(5, actor)
    assert traj["next", "recurrent_state"].abs().max() > 1e-3 and traj["action"].abs().max() > 1e-3
    plain, _ = make_actor_critic(_cfg("network.center_actor=false"), env)
    env.base_env.initial = FixedState(target)
    assert env.rollout(40, _shake(plain))["next", "distance"].max() > 1e-3


@torch.no_grad()   # the env's steps without the gradient path's compilation
def test_the_memory_starts_from_zero_at_each_episode_start():
    torch.manual_seed(1)
    cfg = _cfg("env.horizon=4")
    target = make_env(cfg, batch=1).base_env.target.clone()
    starts = target + 0.2 * torch.randn(5, target.shape[-1], dtype=target.dtype)
    env = make_env(cfg, batch=3, train=False, initial=StateList(starts))
    actor, _ = _shake(make_actor_critic(cfg, env)[0]), None
    traj = env.rollout(10, actor, break_when_any_done=False)   # two resets inside the rollout
    first = traj["is_init"][..., 0]
    assert first[:, 0].all() and first[:, 4].all() and first.sum() == 3 * 3
    # at an episode's first step the memory is the GRU's step from zero on that reading alone
    gru = actor.gru.gru
    x = traj["observation"][first] - actor.module[0].module.center
    h = gru(x[:, None], torch.zeros(1, x.shape[0], gru.hidden_size))[1][0]
    torch.testing.assert_close(traj["next", "recurrent_state"][first][:, 0], h)
    assert (traj["recurrent_state"][first] == 0).all()
    # inside an episode it is carried: the step's input memory is the previous step's output
    inside = ~first[:, 1:]
    torch.testing.assert_close(traj["recurrent_state"][:, 1:][inside], traj["next", "recurrent_state"][:, :-1][inside])


@torch.no_grad()   # the env's steps without the gradient path's compilation
def test_the_ddpg_loss_reads_the_stored_memory_now_and_at_the_next_step():
    torch.manual_seed(2)
    cfg = _cfg()
    env = make_env(cfg, batch=4, train=False)
    actor, critic = make_actor_critic(cfg, env)
    loss, _ = make_loss(cfg, _shake(actor), critic, env)
    keys = stored_keys(loss)
    assert "recurrent_state" in keys and ("next", "recurrent_state") in keys and ("next", "is_init") in keys
    data = env.rollout(6, actor, break_when_any_done=False).reshape(-1).select(*keys)
    base = loss(data.clone())
    moved = data.clone()
    moved["recurrent_state"] += 1.0
    out = loss(moved)
    assert out["loss_actor"] != base["loss_actor"] and out["loss_value"] == base["loss_value"]
    moved = data.clone()
    moved["next", "recurrent_state"] += 1.0   # the target actor's next action reads the next memory
    out = loss(moved)
    assert out["loss_value"] != base["loss_value"] and out["loss_actor"] == base["loss_actor"]


@torch.no_grad()   # the env's steps without the gradient path's compilation
def test_a_memory_policy_file_rebuilds_the_actor_and_acts_alike(tmp_path):
    from ks_torchrl.pipeline.checkpoint import save_policy_file
    from ks_torchrl.pipeline.evaluate import evaluate_policy, load_policy
    torch.manual_seed(3)
    cfg = _cfg()
    actor, critic = make_actor_critic(cfg, make_env(cfg, batch=1))
    save_policy_file(tmp_path / "p.pt", cfg, _shake(actor), critic, "test", 0, 0)
    cfg2, loaded, _ = load_policy(tmp_path / "p.pt")
    assert isinstance(loaded, MemoryActor) and cfg2.network.memory == "gru"
    a = evaluate_policy(cfg, actor.eval(), n=3, t_end=2.0)
    b = evaluate_policy(cfg2, loaded, n=3, t_end=2.0)
    assert a["final_distance"] == b["final_distance"] and a["mean_action_norm"] > 0


@pytest.mark.parametrize("override, message", [
    ("buffer.reflect=0.5", "buffer.reflect=0.5 is not supported"),
    ("network.memory=lstm", "network.memory='lstm' is not valid"),
    ("network.memory_size=0", "network.memory_size=0 must be positive"),
])
def test_what_the_memory_actor_does_not_train_with_is_refused_in_one_line(override, message):
    with pytest.raises(RecipeError, match=message):
        _cfg(override)
    assert list(_cfg("stages=[distill,apg]").stages) == ["distill", "apg"]   # a recurrent student: distilled


def test_the_plain_tensor_step_is_the_tensordict_call_and_the_closed_loop_backpropagates_through_the_memory():
    from ks_torchrl.agents.apg import APG
    from ks_torchrl.agents.networks import RecurrentPolicy
    torch.manual_seed(4)
    cfg = _cfg()
    env = make_env(cfg, batch=3, train=False)
    actor = _shake(make_actor_critic(cfg, env)[0])
    traj = env.rollout(5, actor, break_when_any_done=False)
    memory = actor.initial_memory(3)
    for k in range(5):   # the closed loop's call gives the env's actions and memories
        a, memory = actor.step(traj["observation"][:, k], memory)
        torch.testing.assert_close(a, traj["action"][:, k])
        torch.testing.assert_close(memory, traj["next", "recurrent_state"][:, k])
    plant = env.base_env.plant
    apg = APG(plant, RecurrentPolicy(actor), horizon=1.0, lr=1e-3)
    starts = plant.target.expand(2, -1) + 0.3 * torch.randn(2, plant.grid_size, dtype=plant.dtype)
    out = apg.rollout(starts)
    assert out.memory.shape == (2, 1, 16) and out.memory.abs().max() > 0
    out.distances[:, -1].sum().backward()
    recurrent = actor.gru.gru.weight_hh_l0.grad   # reached only through the memory carried between steps
    assert recurrent is not None and recurrent.abs().max() > 0


def _shac(tmp_path, *extra):
    from ks_torchrl.pipeline.stages import SHACStage
    cfg = load_config("smoke", [*MEMORY, "stages=[shac]", "network.center_actor=true", "shac.batch=4",
                                "shac.horizon=1.0", "shac.validate_every=0", "shac.warmup=0", "shac.iterations=10",
                                "shac.value_updates=2", "shac.value_batch=16", "env.horizon=6", *extra])
    return SHACStage(cfg, tmp_path, log=lambda *a: None)


def test_shac_carries_the_memory_across_its_windows_and_a_restart_starts_from_zero(tmp_path):
    from ks_torchrl.agents.networks import RecurrentPolicy
    from ks_torchrl.plant import closed_loop
    torch.manual_seed(6)
    trainer = _shac(tmp_path)
    algo, actor = trainer.algo, _shake(trainer.actor)
    assert isinstance(algo.policy, RecurrentPolicy) and algo.recurrent
    algo._ensure_started()
    algo.age.zero_()
    algo.age[0] = algo.episode - algo.steps   # row 0 ends its episode with this window
    start, memory = algo.states.clone(), algo.memory.clone()
    with torch.no_grad():   # the window, as the next iteration will run it
        whole = closed_loop(algo.plant, start, algo.steps, policy=algo.policy, frames=algo.frames, history=algo.history,
                            memory=memory)
    algo.step(train_actor=False)
    assert memory.abs().max() == 0 and whole.memory[1:].abs().min() > 0
    torch.testing.assert_close(algo.memory[1:], whole.memory[1:])   # the next window starts where this one ended
    torch.testing.assert_close(algo.states[1:], whole.states[1:, -1])
    assert algo.memory[0].abs().max() == 0 and algo.resets == 1      # a restarted trajectory: the memory at rest
    carried = algo.memory.clone()
    algo.age.zero_()   # no restart after the second window either
    with torch.no_grad():   # the second window starts from the first one's memory, not from rest
        again = closed_loop(algo.plant, algo.states, algo.steps, policy=algo.policy, frames=algo.frames,
                            history=algo.history, memory=carried)
        rest = closed_loop(algo.plant, algo.states, algo.steps, policy=algo.policy, frames=algo.frames,
                           history=algo.history, memory=torch.zeros_like(carried))
    algo.step(train_actor=False)
    torch.testing.assert_close(algo.states, again.states[:, -1])
    assert not torch.allclose(again.states[:, -1], rest.states[:, -1])
    # two windows with the memory carried over are one closed loop of both
    with torch.no_grad():
        first = closed_loop(algo.plant, start, 3, policy=algo.policy, frames=1, memory=memory)
        second = closed_loop(algo.plant, first.states[:, -1], 2, policy=algo.policy, frames=1,
                             history=first.observations[:, -1].float(), memory=first.memory)
        long = closed_loop(algo.plant, start, 5, policy=algo.policy, frames=1, memory=memory)
    torch.testing.assert_close(second.states, long.states[:, 3:])
    torch.testing.assert_close(second.memory, long.memory)


def test_shac_trains_the_memory_through_the_loop_and_its_value_reads_the_actor_at_rest(tmp_path):
    from ks_torchrl.agents.networks import MemoryAtRest
    torch.manual_seed(7)
    trainer = _shac(tmp_path)
    actor = trainer.actor
    at_rest = trainer.algo.value.module.actor   # the value's frozen copy of the starting actor
    assert isinstance(at_rest, MemoryAtRest)
    target_obs = trainer.env.base_env.plant.observe(trainer.env.base_env.target.reshape(1, -1)).float()
    assert at_rest(target_obs).abs().max() == 0   # the centred actor's zero action at the target
    o = torch.randn(3, target_obs.shape[-1])
    torch.testing.assert_close(at_rest(o), actor.head(torch.cat([torch.zeros(3, actor.memory_size), o], -1)))
    assert at_rest(o).abs().min() > 0
    _shake(actor)
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    stats = trainer.algo.step()
    assert stats["skipped"] == 0 and torch.isfinite(torch.tensor(stats["loss"]))
    moved = {k for k, v in actor.state_dict().items() if not torch.equal(v, before[k])}
    assert any("weight_hh" in k for k in moved) and any("weight_ih" in k for k in moved), moved


SEQ = ["buffer.prioritized=false", "buffer.slice_len=6", "optim.batch_size=24", "loss.n_steps=1", "env.num_envs=4",
       "collector.frames_per_batch=40", "env.horizon=15"]


def _sequences(burn_in=0):
    """Slices of a memory actor's collected episodes, as the ddpg stage samples them, and the parts."""
    from ks_torchrl.agents.ddpg import TRAJECTORY_KEY, make_buffer, make_collector
    from ks_torchrl.agents.losses import MemoryBurnIn
    torch.manual_seed(5)
    cfg = _cfg(*SEQ, f"buffer.burn_in={burn_in}")
    env = make_env(cfg, batch=4, train=False)
    actor, critic = make_actor_critic(cfg, env)
    loss, _ = make_loss(cfg, _shake(actor), critic, env)
    with torch.no_grad():
        for p in loss.target_actor_network_params.values(True, True):   # a target actor unlike the online one
            p.add_(0.1 * torch.randn_like(p))
    buffer = make_buffer(cfg)
    keys = [*stored_keys(loss), TRAJECTORY_KEY]
    for batch in make_collector(cfg, env, actor, total_frames=160):   # 4 batches of 10 steps a plant
        buffer.extend(batch.reshape(-1).select(*keys))   # as the ddpg stage stores it
    sample = buffer.sample().reshape(-1, 6)
    return cfg, actor, critic, loss, sample, MemoryBurnIn(actor, burn_in)


def _by_hand(loss, actor, s, gamma):
    """DDPG's two losses on sequences ``s`` (B, T), written out step by step."""
    def run(params, obs, memory):   # from the memory stored at the sequence's start
        with params.to_module(actor):
            actions = []
            for t in range(obs.shape[1]):
                a, memory = actor.step(obs[:, t], memory)
                actions.append(a)
        return torch.stack(actions, 1)

    def q(params, obs, state, action):
        with params.to_module(loss.value_network):
            return loss.value_network.module(obs, state, action)[..., 0]
    a = run(loss.actor_network_params, s["observation"], s["recurrent_state"][:, 0])
    actor_loss = -q(loss.value_network_params.detach(), s["observation"], s["state"], a).mean()
    n = s["next"]
    with torch.no_grad():
        a_next = run(loss.target_actor_network_params, n["observation"], n["recurrent_state"][:, 0])
        target = (n["reward"][..., 0] + gamma * (~n["terminated"][..., 0]).float()
                  * q(loss.target_value_network_params, n["observation"], n["state"], a_next))
    value_loss = (q(loss.value_network_params, s["observation"], s["state"], s["action"]) - target).pow(2).mean()
    return actor_loss, value_loss


def test_the_loss_of_a_sequence_equals_the_loss_written_out_step_by_step():
    from torchrl.modules import set_recurrent_mode
    cfg, actor, _, loss, s, _ = _sequences()
    assert s.shape == (4, 6)
    traj = s["collector", "traj_ids"]
    assert (traj == traj[:, :1]).all()   # one episode of one plant per sequence
    torch.testing.assert_close(s["observation"][:, 1:], s["next", "observation"][:, :-1])   # consecutive steps
    assert s["is_init"][:, 0].all()   # SliceSampler marks each start: recurrent mode reads the stored memory there
    with set_recurrent_mode(True):
        out = loss(s.clone())
    actor_loss, value_loss = _by_hand(loss, actor, s, cfg.loss.gamma)
    torch.testing.assert_close(out["loss_actor"], actor_loss)
    torch.testing.assert_close(out["loss_value"], value_loss)
    for key in ("recurrent_state", ("next", "recurrent_state")):   # both memories reach the loss, each its own part
        moved = s.clone()
        moved[key][:, 0] += 1.0
        with set_recurrent_mode(True):
            changed = loss(moved)
        assert (changed["loss_actor"] != out["loss_actor"]) == (key == "recurrent_state")
        assert (changed["loss_value"] != out["loss_value"]) == (key != "recurrent_state")


def test_no_memory_crosses_an_episode_start_in_what_the_collector_stores():
    """A sequence that starts an episode starts from zero: the env's primer zeroes the stored memory
    at a reset inside a collector's batch, and zero is what the actor read there."""
    from ks_torchrl.agents.ddpg import make_collector
    torch.manual_seed(6)
    cfg = _cfg(*SEQ)
    env = make_env(cfg, batch=4, train=False)
    actor = _shake(make_actor_critic(cfg, env)[0])
    data = torch.cat([b.clone() for b in make_collector(cfg, env, actor, total_frames=80)], 1)   # (plants, 20)
    init = data["is_init"][..., 0]
    assert init[:, 15].all() and init.sum() == 2 * 4   # the reset after 15 steps
    assert (data["recurrent_state"][init] == 0).all() and data["recurrent_state"][:, 14].abs().max() > 0
    with torch.no_grad():
        memory = actor.step(data["observation"][:, 15], torch.zeros(4, 1, 16))[1]
    torch.testing.assert_close(data["next", "recurrent_state"][:, 15], memory)


def test_the_burn_in_refreshes_both_memories_of_the_first_kept_step():
    cfg, actor, _, loss, s, burn = _sequences(burn_in=2)
    out = burn(s.clone())
    assert out.shape == (4, 4)
    with torch.no_grad():
        memory = s["recurrent_state"][:, 0]
        for t in range(2):
            memory = actor.step(s["observation"][:, t], memory)[1]
        torch.testing.assert_close(out["recurrent_state"][:, 0], memory)
        torch.testing.assert_close(out["next", "recurrent_state"][:, 0], actor.step(out["observation"][:, 0], memory)[1])
    torch.testing.assert_close(out["observation"], s["observation"][:, 2:])


@torch.no_grad()   # the env's steps without the gradient path's compilation
def test_parameter_noise_perturbs_the_head_and_leaves_the_memory_as_the_actor_keeps_it():
    from ks_torchrl.agents.ddpg import exploration_parts, make_exploration
    torch.manual_seed(7)
    cfg = _cfg("exploration.param_noise=true", "exploration.ou_sigma=0", "exploration.param_init_std=0.5")
    env = make_env(cfg, batch=3, train=False)
    actor = _shake(make_actor_critic(cfg, env)[0])
    explorer = make_exploration(cfg, actor, env)
    noise, _ = exploration_parts(explorer)
    assert noise.in_key == "features" and noise.actor_net is actor.head
    traj = env.rollout(6, explorer)
    with torch.no_grad():
        clean = actor(traj.select("observation", "recurrent_state", "is_init").clone())
    torch.testing.assert_close(clean["next", "recurrent_state"], traj["next", "recurrent_state"])
    assert (clean["action"] - traj["action"]).abs().max() > 1e-3
    assert noise.adapt(traj["features"].transpose(0, 1)) > 0


@pytest.mark.parametrize("override, message", [
    ("buffer.slice_len=7", "does not go with optim.batch_size=24 \\(not a multiple of it\\)"),
    ("buffer.slice_len=12", "does not go with 10 steps a plant per batch"),
    ("buffer.burn_in=6", "buffer.burn_in=6 must be below buffer.slice_len=6"),
    ("buffer.prioritized=true", "does not go with buffer.prioritized=true"),
])
def test_a_sequence_replay_that_cannot_work_is_refused_in_one_line(override, message):
    with pytest.raises(RecipeError, match=message):
        _cfg(*SEQ, override)
    with pytest.raises(RecipeError, match="buffer.burn_in=2 must be below buffer.slice_len=0"):
        load_config("E2_sensors", ["buffer.burn_in=2"])
    with pytest.raises(RecipeError, match="does not go with network.memory=none"):
        load_config("E2_sensors", ["buffer.slice_len=4", "buffer.prioritized=false", "loss.n_steps=1", "optim.batch_size=200"])
