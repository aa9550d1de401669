"""The recipe's typed schema: one dataclass per section, each with the checks that its types cannot express beside it.
:func:`~ks_torchrl.pipeline.config.load_config` merges a recipe onto :class:`TrainConfig`
(OmegaConf structured config: an unknown key or a value of the wrong type fails there) and then
calls :func:`~ks_torchrl.pipeline.config.validate`: every section's ``check``, the sections of
the recipe's stages, and the rules that span sections (written once, there). Every failure is one
:class:`RecipeError` line naming the key and the value.

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.structured(TrainConfig(name="example"))
    >>> list(cfg.stages), cfg.loss.algorithm
    (['ddpg'], 'ddpg')
    >>> cfg.apg.lr = 0.0
    >>> ApgConfig.check(cfg.apg, cfg)
    Traceback (most recent call last):
    ...
    ks_torchrl.pipeline.checks.RecipeError: apg.lr=0.0 must be positive
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

import torch
from omegaconf import MISSING

from ..envs.systems import SYSTEMS
from ..solver.actuation import RENAMED as RENAMED_NORMALISATIONS
from .checks import RecipeError, check_init, choice, non_negative, positive, require_labels, unit_interval
from .size import PlaneConfig, PretrainConfig, SizeConfig, check_local, check_size


#: The stages a recipe can list (``stages: [ddpg, apg]``), the sections each reads, and whether it uses the
#: model (the solver, its gradient or the true state: those refuse sensor noise and delay, which it lacks).
STAGE_SECTIONS = {"teacher": ("teacher",), "ddpg": ("loss", "optim", "exploration", "buffer", "collector"),
                  "apg": ("apg",), "shac": ("shac",), "distill": ("distill",), "pretrain": ("pretrain",)}
MODEL_STAGES = ("teacher", "apg", "shac", "distill")
#: Stages that train from scratch (the first, after the teacher stage); the others start from the policy handed on.
FIRST_STAGES = ("ddpg", "distill", "pretrain")
#: ``distill.teacher``'s value for the actor of the run's own teacher stage (``stages: [teacher, distill, ...]``).
TEACHER_FROM_STAGE = "stage"


@dataclass
class EnvConfig(SizeConfig, PlaneConfig):
    system: str = "ks"                  # a name in ks_torchrl.envs.SYSTEMS (ks, burgers, or registered)
    target: str = "E2"
    num_envs: int = 16                  # plants stepped together
    control_interval: int = 5           # solver steps per action (dt = 0.05)
    horizon: int = 200                  # control steps per training episode
    reward: str = "distance"            # distance | squared_distance | log_distance
    reward_scale: float = 1.0
    action_cost: float = 0.0            # reward -= reward_scale * action_cost * sum(a^2)
    distance_cost: float = 0.0          # reward -= reward_scale * distance_cost * d (slope far away)
    divergence_threshold: float = 10.0  # RMS distance that ends an episode
    divergence_penalty: float = -100.0
    actuator_normalisation: str = "std"   # std | peak | area | variance (recipes/base.yaml: variance)
    action_bound: float = 0.5
    near_target_fraction: float = 0.0   # fraction of training resets near the target (curriculum)
    near_target_rms: float = 0.3
    scheme: str = "sirk3"
    solver_backend: str = "fft"         # fft | dense (dense matrices: faster at small batches, N = 64)
    compile_solver: bool = False        # torch.compile blocks of solver steps (CUDA graphs on CUDA)
    compile_gradient: bool = True       # torch.compile the adjoint sweeps of the model-based stages (APG, optimiser, MPC)
    solver_gradient: str = "adjoint"    # adjoint (the dense plan's reverse sweep; a box: checkpoint) | autograd (FFT steps) | checkpoint
    dtype: str = "float64"
    device: str = "cpu"
    sensor_noise: float = 0.0
    observation_delay: int = 0
    frame_stack: int = 1                # >1: CatFrames history of observations

    @staticmethod
    def check(env, cfg) -> None:
        choice("env.system", env.system, sorted(SYSTEMS))
        choice("env.target", env.target, SYSTEMS[env.system].targets)
        choice("env.reward", env.reward, ("distance", "squared_distance", "log_distance"))
        old = env.actuator_normalisation
        if old in RENAMED_NORMALISATIONS:
            raise RecipeError(f"env.actuator_normalisation={old} was renamed to {RENAMED_NORMALISATIONS[old]}: "
                              f"write env.actuator_normalisation={RENAMED_NORMALISATIONS[old]}")
        choice("env.actuator_normalisation", env.actuator_normalisation, ("std", "peak", "area", "variance"))
        choice("env.dtype", env.dtype, ("float32", "float64"))
        choice("env.scheme", env.scheme, ("sirk3", "ars443", "etdrk4", "etdrk2"))
        choice("env.solver_backend", env.solver_backend, ("fft", "dense"))
        choice("env.solver_gradient", env.solver_gradient, ("adjoint", "autograd", "checkpoint"))
        if not (env.device == "cpu" or env.device.startswith("cuda")):
            raise RecipeError(f"env.device={env.device!r} is not valid; valid values: cpu, cuda, cuda:<index>")
        if env.device.startswith("cuda") and not torch.cuda.is_available():
            raise RecipeError(f"env.device={env.device!r} but CUDA is not available on this machine")
        positive("env", env, ("num_envs", "control_interval", "horizon"))
        non_negative("env", env, ("action_cost", "distance_cost"))
        unit_interval("env", env, ("near_target_fraction",))
        check_size(env)


@dataclass
class NetworkConfig:
    actor_hidden: list = field(default_factory=lambda: [128, 64])
    actor_activations: list = field(default_factory=lambda: ["swish", "tanh"])
    critic_hidden: list = field(default_factory=lambda: [256, 128])
    critic_activations: list = field(default_factory=lambda: ["swish", "swish"])
    critic_keys: list = field(default_factory=lambda: ["observation"])  # add "state" for an asymmetric critic
    center_actor: bool = False          # actor exactly zero at the target's observation (CenteredAtTarget)
    actor_key: str = "observation"      # what the actor (the controller) sees: observation (sensors) | state
    memory: str = "none"                # none | gru: a recurrent actor (MemoryActor: TorchRL's GRUModule)
    memory_size: int = 64               # the GRU's hidden units
    actor: str = "dense"                # dense (one MLP over every sensor) | local (one agent per actuator, shared)
    local_window: int = 2               # local: the sensors each agent reads (its nearest, left to right)
    local_setpoint: bool = False        # local: each agent also reads the target's readings in its window
    local_critic: str = "local"         # local: per agent (independent DDPG) | state: the full state beside

    @staticmethod
    def check(network, cfg) -> None:
        choice("network.actor_key", network.actor_key, ("observation", "state"))
        choice("network.memory", network.memory, ("none", "gru"))
        positive("network", network, ("memory_size",))
        if network.memory != "none" and "ddpg" in cfg.stages and cfg.buffer.reflect > 0:   # of single steps
            raise RecipeError(f"network.memory={network.memory}: the ddpg stage replays unreflected sequences; "
                              f"buffer.reflect={cfg.buffer.reflect} is not supported")
        for key in network.critic_keys:
            choice("network.critic_keys", key, ("observation", "state", "fourier"))
        check_local(network, cfg)


@dataclass
class LossConfig:
    """The ``ddpg`` stage's loss (TorchRL's DDPGLoss or TD3Loss, agents/losses.py)."""
    algorithm: str = "ddpg"             # ddpg | td3
    gamma: float = 0.99
    n_steps: int = 1                    # >1: n-step returns (NStepReturns on TorchRL's MultiStep)
    tau: float = 0.005                  # SoftUpdate rate of the target networks
    loss_function: str = "l2"
    td3_policy_noise: float = 0.1
    td3_noise_clip: float = 0.25
    td3_actor_every: int = 2

    @staticmethod
    def check(loss, cfg) -> None:
        choice("loss.algorithm", loss.algorithm, ("ddpg", "td3"))
        if loss.n_steps < 1:
            raise RecipeError(f"loss.n_steps={loss.n_steps} must be >= 1 (1: one-step TD targets)")
        if not 0 < loss.gamma < 1:
            raise RecipeError(f"loss.gamma={loss.gamma} must be in (0, 1)")


@dataclass
class ApgConfig:
    """The ``apg`` stage: the actor trained through the differentiable closed loop (agents/apg.py). Uses the model."""
    iterations: int = 300
    batch: int = 64                     # starts per iteration (training bank)
    horizon: float = 20.0               # time units of each differentiable rollout
    lr: float = 1e-3
    validate_every: int = 25            # iterations (0: none)
    init: str = ""                      # a first stage's start: a policy file or a shipped name (E1, seeds/E1_1)
    objective: str = "log_distance"     # log_distance | soft_time (the minimum-time surrogate of `optimal`)
    tau: float = 0.25                   # soft_time's width in log distance

    @staticmethod
    def check(apg, cfg) -> None:
        choice("apg.objective", apg.objective, ("log_distance", "soft_time"))
        check_init("apg.init", apg.init)
        positive("apg", apg, ("iterations", "batch", "horizon", "lr", "tau"))


@dataclass
class ShacConfig:
    """The ``shac`` stage: SHAC through the differentiable closed loop (agents/shac.py): short windows
    of the actor's loop, a learned value at their end. Uses the model."""
    iterations: int = 500               # iterations, the value-only warm-up included
    warmup: int = 100                   # first iterations that train the value only
    batch: int = 64                     # trajectories run side by side, continued across iterations
    horizon: float = 10.0               # time units of each window (h)
    gamma: float = 0.99                 # per control step
    lmbda: float = 0.95                 # TD(lambda) of the value's targets
    actor_lr: float = 3e-4
    value_lr: float = 1e-3
    value_updates: int = 16             # value minibatch steps per iteration
    value_batch: int = 256
    target_alpha: float = 0.2           # target value <- alpha target + (1 - alpha) value, each iteration
    grad_clip: float = 1.0              # of the actor's gradient norm
    reward: str = "env"                 # env (the recipe's reward) | soft_time (minimum-time surrogate per step)
    tau: float = 0.25                   # soft_time's width in log distance (shac.reward=soft_time)
    validate_every: int = 50            # iterations (0: none)
    init: str = ""                      # a first stage's start: a policy file (actor and critic) or a shipped name

    @staticmethod
    def check(s, cfg) -> None:
        choice("shac.reward", s.reward, ("env", "soft_time"))
        check_init("shac.init", s.init)
        positive("shac", s, ("iterations", "batch", "horizon", "actor_lr", "value_lr", "value_batch", "grad_clip",
                             "tau"))
        non_negative("shac", s, ("warmup", "value_updates", "validate_every"))
        unit_interval("shac", s, ("gamma", "lmbda", "target_alpha"))
        if s.warmup >= s.iterations:
            raise RecipeError(f"shac.warmup={s.warmup} leaves none of shac.iterations={s.iterations} to the actor")
        if cfg.network.actor_key not in (keys := list(cfg.network.critic_keys)):
            raise RecipeError(f"the shac stage's value reads network.critic_keys={keys}, which must include the "
                              f"actor's input network.actor_key={cfg.network.actor_key!r}")
        if "fourier" in keys:
            raise RecipeError("the shac stage's value reads the sensors and the state, not 'fourier' "
                              f"(network.critic_keys={keys})")


@dataclass
class DistillConfig:
    """The ``distill`` stage: the sensor actor distilled from a teacher by DAgger (agents/dagger.py,
    pipeline/stages/distill.py). Uses the model, but for the proportional teacher (it reads the sensors)."""
    # stage: the actor the run's teacher stage trains (stages: [teacher, distill, ...]); mpc; lqr; proportional;
    # or a full-state policy (network.actor_key=state) of a file or a shipped name, which drops the teacher stage
    teacher: str = "mpc"
    labels: str = ""                    # a labels file (a run's labels.pt) or a shipped target (E1, E3): fitted first
    rounds: int = 4                     # DAgger rounds, each labelling `starts` x `steps` visited states by the MPC
    starts: int = 64                    # training-bank starts per round
    steps: int = 80                     # control steps per round's rollouts
    beta: float = 0.5                   # teacher share of round r: beta ** r, 1 in round 0; with labels given beta ** (r + 1)
    fit_updates: int = 4000             # regression steps after each round (and on the given labels)
    batch: int = 256                    # pairs per regression step
    trajectories: int = 32              # a recurrent student's batch: whole trajectories, `batch` of their steps regressed
    lr: float = 1e-3
    weight_decay: float = 0.0
    reflect: float = 0.5                # share of each regression batch mirrored by v(x) -> -v(-x) (ks only)
    max_pairs: int = 200000
    state_head: float = 0.0             # > 0: loss weight of a head predicting the state from the last hidden layer
    lqr_action_weight: float = 1e-3     # distill.teacher=lqr: LQR's action weight (agents/linear.py)
    proportional_gain: float = 8.0      # distill.teacher=proportional: k of a_i = -k (y_i - y_i*)
    mpc_horizon: float = 20.0           # the teacher (agents/mpc.py): time units planned ahead
    mpc_iters: int = 5                  # Adam iterations per control step on the shifted plan
    mpc_first_iters: int = 400          # iterations of each round's first plan (from zero actuation)
    mpc_lr: float = 0.05
    mpc_objective: str = "soft_time"
    mpc_tau: float = 0.25               # soft_time's width in log distance (the teacher's objective)

    @staticmethod
    def check(d, cfg) -> None:
        if cfg.network.actor_key != "observation":
            raise RecipeError(f"the distill stage trains the sensor actor; network.actor_key="
                              f"{cfg.network.actor_key!r} is not supported")
        positive("distill", d, ("starts", "steps", "batch", "trajectories", "lr", "max_pairs", "fit_updates",
                                "mpc_horizon", "mpc_first_iters", "mpc_lr", "mpc_tau"))
        non_negative("distill", d, ("rounds", "mpc_iters", "weight_decay", "state_head"))
        if d.labels and (d.state_head > 0 or cfg.network.memory != "none"):   # a labels file holds pairs only
            what = f"network.memory={cfg.network.memory}" if cfg.network.memory != "none" else f"distill.state_head={d.state_head}"
            raise RecipeError(f"{what} needs the states of the rounds' trajectories; distill.labels holds pairs only")
        if d.teacher == TEACHER_FROM_STAGE and "teacher" not in cfg.stages:
            raise RecipeError(f"distill.teacher={d.teacher} is the teacher stage's actor, but stages="
                              f"{list(cfg.stages)} has no teacher stage: write stages=[teacher,{','.join(cfg.stages)}] "
                              f"or name a teacher (mpc, a full-state policy file or shipped name)")
        check_init("distill.teacher", "" if d.teacher in ("mpc", "lqr", "proportional", TEACHER_FROM_STAGE) else d.teacher)
        if d.rounds == 0 and not d.labels:
            raise RecipeError("distill.rounds=0 needs distill.labels (a labels file or a shipped target)")
        if d.labels:
            require_labels(d.labels)   # a missing file fails here, before a run folder exists
        if d.rounds * d.starts * d.steps > d.max_pairs:
            raise RecipeError(f"distill.max_pairs={d.max_pairs} is below the {d.rounds * d.starts * d.steps} pairs "
                              f"of {d.rounds} rounds of {d.starts} x {d.steps}: older pairs would be overwritten")
        unit_interval("distill", d, ("beta", "reflect"))
        if d.reflect > 0 and cfg.env.system != "ks":
            raise RecipeError(f"distill.reflect={d.reflect} needs env.system=ks, not {cfg.env.system!r}")
        choice("distill.mpc_objective", d.mpc_objective, ("log_distance", "soft_time"))


@dataclass
class TeacherConfig:
    """The ``teacher`` stage: a full-state teacher trained inside the run (``<run>/teacher/``) by its
    own recipe's stages, handed to the distill stage that follows as its teacher (pipeline/stages/teacher.py).
    The teacher's recipe is read with the run's ``seed``, ``env``, ``eval`` and ``logger`` settings,
    threads and compilation, then ``overrides``. Uses the model: the teacher reads the simulated state."""
    recipe: str = ""                    # the teacher's recipe; "": the run's base recipe with network.actor_key=state
    overrides: list = field(default_factory=list)   # key=value on the teacher's recipe, after the run's settings

    @staticmethod
    def check(t, cfg) -> None:
        stages = list(cfg.stages)
        if stages[:2] != ["teacher", "distill"]:
            raise RecipeError(f"stages={stages}: the teacher stage comes first and hands its actor to the distill "
                              f"stage, which follows it")
        if cfg.distill.teacher != TEACHER_FROM_STAGE:   # load_config drops the stage where a teacher is named
            raise RecipeError(f"stages={stages} with distill.teacher={cfg.distill.teacher!r}: the teacher stage's "
                              f"actor is distill.teacher={TEACHER_FROM_STAGE}")
        for item in t.overrides:
            if "=" not in str(item):
                raise RecipeError(f"teacher.overrides: {item!r} is not of the form key=value")


@dataclass
class OptimConfig:
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    batch_size: int = 200
    updates_per_batch: int = 40         # gradient updates per collected batch
    grad_clip: float = 10.0             # of the gradient norm (the apg stage's too)
    weight_decay: float = 0.0

    @staticmethod
    def check(optim, cfg) -> None:
        positive("optim", optim, ("batch_size",))


@dataclass
class ExplorationConfig:
    param_noise: bool = True
    param_init_std: float = 0.05
    param_target_std: float = 0.2       # target std of the action perturbation (N1)
    param_target_std_end: float = 0.02
    param_anneal_batches: int = 1000
    param_adapt_factor: float = 1.05
    param_resample_every: int = 50      # control steps
    ou_sigma: float = 0.1               # N2
    ou_theta: float = 0.15
    ou_sigma_end: float = 0.05
    ou_anneal_frames: int = 200000


@dataclass
class BufferConfig:
    size: int = 1000000
    prioritized: bool = True
    alpha: float = 0.6
    beta: float = 0.4
    reflect: float = 0.0                # share of each sample mirrored by v(x) -> -v(-x) (ReflectionAugmentation)
    slice_len: int = 0                  # >0 (network.memory): sequences of this many steps (TorchRL's SliceSampler)
    burn_in: int = 0                    # of each sequence, the first steps that only refresh the memory (no loss)

    @staticmethod
    def check(buffer, cfg) -> None:
        positive("buffer", buffer, ("size",))
        non_negative("buffer", buffer, ("slice_len", "burn_in"))
        if buffer.slice_len:
            chunk = cfg.collector.frames_per_batch // cfg.env.num_envs
            for what, bad in ((f"network.memory={cfg.network.memory}", cfg.network.memory == "none"),
                              ("buffer.prioritized=true", buffer.prioritized),
                              (f"loss.n_steps={cfg.loss.n_steps}", cfg.loss.n_steps > 1),
                              (f"optim.batch_size={cfg.optim.batch_size} (not a multiple of it)",
                               cfg.optim.batch_size % buffer.slice_len),
                              (f"{chunk} steps a plant per batch (collector.frames_per_batch / env.num_envs)",
                               buffer.slice_len > chunk)):
                if bad:
                    raise RecipeError(f"buffer.slice_len={buffer.slice_len} (sequence replay of a memory actor) does "
                                      f"not go with {what}")
        if buffer.burn_in and buffer.burn_in >= max(1, buffer.slice_len):
            raise RecipeError(f"buffer.burn_in={buffer.burn_in} must be below buffer.slice_len={buffer.slice_len}")
        unit_interval("buffer", buffer, ("reflect",))
        if buffer.reflect > 0 and cfg.env.system != "ks":
            raise RecipeError(f"buffer.reflect={buffer.reflect} needs env.system=ks (the reflection of the "
                              f"paper's actuators and sensors), not {cfg.env.system!r}")
        if buffer.reflect > 0 and "fourier" in cfg.network.critic_keys:
            raise RecipeError("buffer.reflect needs a critic without the 'fourier' key (only observation, state "
                              "and action are mirrored)")


@dataclass
class CollectorConfig:
    frames_per_batch: int = 160
    total_frames: int = 320000
    init_random_frames: int = 3200
    num_workers: int = 0                # >0: this many env workers on `backend` (OU noise only)
    backend: str = "process"            # for num_workers > 0: process (local) | ray
    start_method: str = "spawn"         # of the process backend's workers: spawn (TorchRL's) | forkserver | fork
    ray_init: dict = field(default_factory=dict)   # ray.init arguments, e.g. {address: auto} for a cluster
    ray_cpus_per_worker: float = 1.0
    # with workers: a call into them (a batch, a weight sync) that takes longer than
    # max(stall_floor_s, stall_factor x the median batch time) is a stuck worker (exit 75)
    stall_factor: float = 20.0
    stall_floor_s: float = 60.0

    @staticmethod
    def check(col, cfg) -> None:
        choice("collector.backend", col.backend, ("process", "ray"))
        choice("collector.start_method", col.start_method, ("spawn", "forkserver", "fork"))
        positive("collector", col, ("frames_per_batch", "total_frames", "stall_factor", "stall_floor_s"))
        if col.frames_per_batch % cfg.env.num_envs:
            raise RecipeError(f"collector.frames_per_batch={col.frames_per_batch} must be a multiple of "
                              f"env.num_envs={cfg.env.num_envs}")
        workers = col.num_workers
        non_negative("collector", col, ("num_workers",))
        if workers > 0 and cfg.env.num_envs % workers:
            raise RecipeError(f"env.num_envs={cfg.env.num_envs} must be a multiple of collector.num_workers={workers}")
        if workers > 0 and cfg.exploration.param_noise:
            raise RecipeError(f"collector.num_workers={workers} needs exploration.param_noise=false: the parameter "
                              "noise of each plant and its adaptation live in the training process")


@dataclass
class LoggerConfig:
    backend: str = "csv"                # csv | wandb | tensorboard | none
    wandb_mode: str = "offline"         # offline | online | disabled
    project: str = "ks_torchrl"
    log_every: int = 1                  # collector batches
    progress_every_s: float = 30.0      # a progress line this often when stdout is not a terminal (0: none)

    @staticmethod
    def check(logger, cfg) -> None:
        choice("logger.backend", logger.backend, ("csv", "wandb", "tensorboard", "none"))
        choice("logger.wandb_mode", logger.wandb_mode, ("offline", "online", "disabled"))


@dataclass
class EvalConfig:
    n: int = 128                        # evaluation starts at the end of training (95 % interval about +-8 points)
    t_end: float = 100.0
    success_distance: float = 0.1
    success_within: float = 20.0
    every_frames: int = 0               # the ddpg stage's validation every this many frames (0: none)
    validation_n: int = 8               # plants of each validation (attractor bank disjoint from eval's)

    @staticmethod
    def check(ev, cfg) -> None:
        positive("eval", ev, ("n",))


@dataclass
class TrainConfig:
    name: str = MISSING
    base: str = ""
    seed: int = 0
    threads: int = 0                    # torch threads; 0 keeps torch's default
    compile: bool = False
    cudagraphs: bool = False            # CUDA graph of the update (tensordict's CudaGraphModule); a pass-through on CPU
    checkpoint_every: int = 40000       # frames
    run_dir: str = "runs"
    resume: str = ""
    stages: List[str] = field(default_factory=lambda: ["ddpg"])  # run in order, each handing its policy on
    recipe: str = ""                    # what the run was built from, with overrides: set by load_config
    overrides: list = field(default_factory=list)
    env: EnvConfig = field(default_factory=EnvConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    apg: ApgConfig = field(default_factory=ApgConfig)
    shac: ShacConfig = field(default_factory=ShacConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


#: The sections checked in every recipe (the defaults of each are valid); a stage's own section
#: (apg, shac, distill) is checked when the stage is listed.
ALWAYS_CHECKED = {"env": EnvConfig, "network": NetworkConfig, "loss": LossConfig, "optim": OptimConfig,
                  "buffer": BufferConfig, "collector": CollectorConfig, "logger": LoggerConfig, "eval": EvalConfig}
STAGE_SCHEMAS = {"teacher": TeacherConfig, "apg": ApgConfig, "shac": ShacConfig, "distill": DistillConfig,
                 "pretrain": PretrainConfig}

__all__ = ["ALWAYS_CHECKED", "FIRST_STAGES", "MODEL_STAGES", "RecipeError", "STAGE_SCHEMAS", "STAGE_SECTIONS",
           "TEACHER_FROM_STAGE", "TrainConfig", "require_labels"]
