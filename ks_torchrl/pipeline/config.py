"""Training recipes: a typed schema, YAML files with a shared base, ``key=value`` overrides.

A recipe is validated against :class:`TrainConfig` (OmegaConf structured config) *before*
anything is built: an unknown key, a value of the wrong type or an unknown target fails with
a message naming it. ``recipes/<name>.yaml`` may name a parent with ``base: <name>``; the
parent is merged first.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import torch
from omegaconf import MISSING, DictConfig, OmegaConf, read_write
from omegaconf.errors import OmegaConfBaseException

from ..envs.systems import SYSTEMS
from ..solver.actuation import RENAMED as RENAMED_NORMALISATIONS

#: The recipes, package data (``ks_torchrl/recipes``; ``recipes/`` of the repository links to it),
#: so that an installed wheel has them too.
RECIPE_DIR = Path(str(resources.files("ks_torchrl") / "recipes"))
LABELS_DIR = Path(str(resources.files("ks_torchrl") / "data" / "labels"))


def shipped_labels(name: str) -> Path | None:
    """Path of the DAgger labels shipped for target ``name`` (``ks_torchrl/data/labels/<name>.pt``), or ``None``."""
    path = LABELS_DIR / f"{name}.pt"
    return path if name and "/" not in name and path.is_file() else None


def labels_file(source: str) -> Path:
    """The labels file ``distill.labels`` names: a path, or a shipped target's labels."""
    if Path(source).is_file():
        return Path(source).resolve()
    shipped = shipped_labels(source)
    if shipped is None:
        raise RecipeError(f"distill.labels={source!r}: no such labels file or shipped target "
                          f"(shipped: {', '.join(sorted(p.stem for p in LABELS_DIR.glob('*.pt'))) or 'none'})")
    return shipped


#: Shipped policies that were renamed: the old name still loads the same file.
RENAMED_POLICIES = {"E1_seed": "E1_std", "E2_seed": "E2_std", "E3_seed": "E3_std"}


def shipped_policy(name: str):
    """Path of the policy shipped for target ``name`` (E1, E2, E3, E1_std, ...), or ``None``."""
    name = RENAMED_POLICIES.get(name, name)
    path = resources.files("ks_torchrl.data").joinpath("policies", f"{name}.pt")
    return Path(str(path)) if path.is_file() else None


def policy_file(source) -> Path | None:
    """The policy file ``source`` names: a path that exists, or a shipped policy's name; ``None`` if neither."""
    return Path(source) if Path(source).exists() else shipped_policy(str(source))


def check_init(key: str, source: str) -> None:
    """``apg.init`` / ``shac.init``: a policy file, or a shipped policy's name (``E1``, ``seeds/E1_1``)."""
    if source and policy_file(source) is None:
        raise RecipeError(f"{key}={source!r}: no such policy file or shipped policy")


@dataclass
class EnvConfig:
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
    dtype: str = "float64"
    device: str = "cpu"
    sensor_noise: float = 0.0
    observation_delay: int = 0
    frame_stack: int = 1                # >1: CatFrames history of observations


@dataclass
class NetworkConfig:
    actor_hidden: list = field(default_factory=lambda: [128, 64])
    actor_activations: list = field(default_factory=lambda: ["swish", "tanh"])
    critic_hidden: list = field(default_factory=lambda: [256, 128])
    critic_activations: list = field(default_factory=lambda: ["swish", "swish"])
    critic_keys: list = field(default_factory=lambda: ["observation"])  # add "state" for an asymmetric critic
    center_actor: bool = False          # actor exactly zero at the target's observation (CenteredAtTarget)
    actor_key: str = "observation"      # what the actor (the controller) sees: observation (sensors) | state


@dataclass
class LossConfig:
    algorithm: str = "ddpg"             # ddpg | td3 | apg (analytic policy gradient, no critic) | distill (DAgger of the MPC)
    gamma: float = 0.99
    n_steps: int = 1                    # >1: n-step returns (NStepReturns on TorchRL's MultiStep)
    tau: float = 0.005                  # SoftUpdate rate of the target networks
    loss_function: str = "l2"
    td3_policy_noise: float = 0.1
    td3_noise_clip: float = 0.25
    td3_actor_every: int = 2


@dataclass
class ApgConfig:
    """``loss.algorithm=apg``: the actor trained through the differentiable closed loop (agents/apg.py)."""
    iterations: int = 300
    batch: int = 64                     # starts per iteration (training bank)
    horizon: float = 20.0               # time units of each differentiable rollout
    lr: float = 1e-3
    validate_every: int = 25            # iterations (0: none)
    init: str = ""                      # start from this policy file's actor (e.g. a DDPG run's policy.pt)
    objective: str = "log_distance"     # log_distance | soft_time (the minimum-time surrogate of `optimal`)
    finetune: bool = False              # with loss.algorithm=ddpg|td3: APG fine-tuning of the final policy (ignored by apg)
    tau: float = 0.25                   # soft_time's width in log distance


@dataclass
class ShacConfig:
    """``loss.algorithm=shac`` or ``shac.finetune``: SHAC through the differentiable closed loop
    (agents/shac.py): short windows of the actor's loop, a learned value at their end. Uses the model."""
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
    validate_every: int = 50            # iterations (0: none)
    init: str = ""                      # start from this policy file's actor and critic (a run's policy.pt, or a shipped name: E1, seeds/E1_1)
    finetune: bool = False              # with loss.algorithm=ddpg|td3|distill: SHAC fine-tuning of the final policy


@dataclass
class DistillConfig:
    """``loss.algorithm=distill``: the sensor actor distilled from the full-state MPC by DAgger
    (agents/dagger.py, pipeline/distill.py). Uses the model (the MPC teacher)."""
    labels: str = ""                    # a labels file (a run's labels.pt) or a shipped target (E1, E3): fitted first
    rounds: int = 4                     # DAgger rounds, each labelling `starts` x `steps` visited states by the MPC
    starts: int = 64                    # training-bank starts per round
    steps: int = 80                     # control steps per round's rollouts
    beta: float = 0.5                   # teacher share of round r: beta ** r, 1 in round 0; with labels given beta ** (r + 1)
    fit_updates: int = 4000             # regression steps after each round (and on the given labels)
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    reflect: float = 0.5                # share of each regression batch mirrored by v(x) -> -v(-x) (ks only)
    max_pairs: int = 200000
    mpc_horizon: float = 20.0           # the teacher (agents/mpc.py): time units planned ahead
    mpc_iters: int = 5                  # Adam iterations per control step on the shifted plan
    mpc_first_iters: int = 400          # iterations of each round's first plan (from zero actuation)
    mpc_lr: float = 0.05
    mpc_objective: str = "soft_time"


@dataclass
class OptimConfig:
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    batch_size: int = 200
    updates_per_batch: int = 40         # gradient updates per collected batch
    grad_clip: float = 10.0
    weight_decay: float = 0.0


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


@dataclass
class LoggerConfig:
    backend: str = "csv"                # csv | wandb | tensorboard | none
    wandb_mode: str = "offline"         # offline | online
    project: str = "ks_torchrl"
    log_every: int = 1                  # collector batches
    progress_every_s: float = 30.0      # a progress line this often when stdout is not a terminal (0: none)


@dataclass
class EvalConfig:
    n: int = 128                        # evaluation starts at the end of training (95 % interval about +-8 points)
    t_end: float = 100.0
    success_distance: float = 0.1
    success_within: float = 20.0
    every_frames: int = 0               # validation every this many frames (0: none); keeps policy_best.pt
    validation_n: int = 8               # plants of each validation (attractor bank disjoint from eval's)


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
    # what the run was built from, set by load_config (run folders and `ks-torchrl report` read them)
    recipe: str = ""
    overrides: list = field(default_factory=list)
    env: EnvConfig = field(default_factory=EnvConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    apg: ApgConfig = field(default_factory=ApgConfig)
    shac: ShacConfig = field(default_factory=ShacConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


class RecipeError(ValueError):
    """A recipe or override that does not fit the schema."""


def available_recipes(recipe_dir: Path = RECIPE_DIR) -> list[str]:
    return sorted(p.stem for p in recipe_dir.glob("*.yaml"))


def _recipe_file(name: str, recipe_dir: Path) -> Path:
    path = Path(name)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    path = recipe_dir / f"{name}.yaml"
    if not path.exists():
        raise RecipeError(f"unknown recipe {name!r}; valid recipes: {', '.join(available_recipes(recipe_dir))}")
    return path


def _load_chain(name: str, recipe_dir: Path, seen=()) -> list[DictConfig]:
    if name in seen:
        raise RecipeError(f"recipe base cycle: {' -> '.join([*seen, name])}")
    raw = OmegaConf.load(_recipe_file(name, recipe_dir))
    parent = raw.get("base", "")
    chain = _load_chain(parent, recipe_dir, (*seen, name)) if parent else []
    return [*chain, raw]


def _merge(schema, parts, what):
    try:
        return OmegaConf.merge(schema, *parts)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or ""
        raise RecipeError(f"{what}: invalid key or value {key!r}: {err.msg if hasattr(err, 'msg') else err}") from None


def load_config(recipe: str = "E2", overrides=(), recipe_dir: Path = RECIPE_DIR) -> DictConfig:
    """Recipe ``recipe`` (name in ``recipes/`` or a YAML path) with ``key=value`` overrides, validated."""
    schema = OmegaConf.structured(TrainConfig)
    cfg = _merge(schema, _load_chain(recipe, recipe_dir), f"recipe {recipe!r}")
    dotlist = []
    for item in overrides:
        if "=" not in item:
            raise RecipeError(f"override {item!r} is not of the form key=value")
        if item.partition("=")[0] in ("recipe", "overrides"):
            raise RecipeError(f"override {item!r}: {item.partition('=')[0]} is set from the recipe and the "
                              "overrides given, not overridden")
        dotlist.append(item)
    if dotlist:
        try:
            over = OmegaConf.from_dotlist(dotlist)
        except OmegaConfBaseException as err:
            raise RecipeError(f"cannot parse overrides {dotlist}: {err}") from None
        cfg = _merge(cfg, [over], "override")
    cfg.recipe, cfg.overrides = str(recipe), dotlist
    validate(cfg)
    OmegaConf.set_readonly(cfg, True)
    return cfg


def saved_config(container: dict) -> DictConfig:
    """A recipe stored in a checkpoint or policy file, merged onto the schema: keys added to the
    schema after it was saved get their defaults, and values renamed since then (an
    ``env.actuator_normalisation`` of ``"seed"``, now ``"std"``) get their new names."""
    cfg = OmegaConf.merge(OmegaConf.structured(TrainConfig), container)
    old = cfg.env.actuator_normalisation
    if old in RENAMED_NORMALISATIONS:
        with read_write(cfg):
            cfg.env.actuator_normalisation = RENAMED_NORMALISATIONS[old]
    return cfg


def validate(cfg: DictConfig) -> None:
    """Checks the schema cannot express: choices and ranges."""
    def choice(key, value, valid):
        if value not in valid:
            raise RecipeError(f"{key}={value!r} is not valid; valid values: {', '.join(map(str, valid))}")

    choice("env.system", cfg.env.system, sorted(SYSTEMS))
    choice("env.target", cfg.env.target, SYSTEMS[cfg.env.system].targets)
    choice("env.reward", cfg.env.reward, ("distance", "squared_distance", "log_distance"))
    old = cfg.env.actuator_normalisation
    if old in RENAMED_NORMALISATIONS:
        raise RecipeError(f"env.actuator_normalisation={old} was renamed to {RENAMED_NORMALISATIONS[old]}: "
                          f"write env.actuator_normalisation={RENAMED_NORMALISATIONS[old]}")
    choice("env.actuator_normalisation", cfg.env.actuator_normalisation, ("std", "peak", "area", "variance"))
    choice("env.dtype", cfg.env.dtype, ("float32", "float64"))
    choice("env.scheme", cfg.env.scheme, ("sirk3", "ars443", "etdrk4"))
    choice("env.solver_backend", cfg.env.solver_backend, ("fft", "dense"))
    device = cfg.env.device
    if not (device == "cpu" or device.startswith("cuda")):
        raise RecipeError(f"env.device={device!r} is not valid; valid values: cpu, cuda, cuda:<index>")
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise RecipeError(f"env.device={device!r} but CUDA is not available on this machine")
    choice("collector.backend", cfg.collector.backend, ("process", "ray"))
    choice("collector.start_method", cfg.collector.start_method, ("spawn", "forkserver", "fork"))
    choice("loss.algorithm", cfg.loss.algorithm, ("ddpg", "td3", "apg", "shac", "distill"))
    if cfg.loss.algorithm == "distill":
        d = cfg.distill
        if cfg.env.sensor_noise > 0 or cfg.env.observation_delay > 0:
            raise RecipeError(f"loss.algorithm=distill does not model sensor noise or delay (env.sensor_noise="
                              f"{cfg.env.sensor_noise}, env.observation_delay={cfg.env.observation_delay})")
        if cfg.network.actor_key != "observation":
            raise RecipeError(f"loss.algorithm=distill trains the sensor actor; network.actor_key="
                              f"{cfg.network.actor_key!r} is not supported")
        for key in ("starts", "steps", "batch", "lr", "max_pairs", "fit_updates", "mpc_horizon", "mpc_first_iters",
                    "mpc_lr"):
            if not d[key] > 0:
                raise RecipeError(f"distill.{key}={d[key]} must be positive")
        for key in ("rounds", "mpc_iters", "weight_decay"):
            if d[key] < 0:
                raise RecipeError(f"distill.{key}={d[key]} must be >= 0")
        if d.rounds == 0 and not d.labels:
            raise RecipeError("distill.rounds=0 needs distill.labels (a labels file or a shipped target)")
        if d.labels:
            labels_file(d.labels)   # a missing file fails here, before a run folder exists
        if d.rounds * d.starts * d.steps > d.max_pairs:
            raise RecipeError(f"distill.max_pairs={d.max_pairs} is below the {d.rounds * d.starts * d.steps} pairs "
                              f"of {d.rounds} rounds of {d.starts} x {d.steps}: older pairs would be overwritten")
        for key in ("beta", "reflect"):
            if not 0 <= d[key] <= 1:
                raise RecipeError(f"distill.{key}={d[key]} must be in [0, 1]")
        if d.reflect > 0 and cfg.env.system != "ks":
            raise RecipeError(f"distill.reflect={d.reflect} needs env.system=ks, not {cfg.env.system!r}")
        choice("distill.mpc_objective", d.mpc_objective, ("log_distance", "soft_time"))
    if cfg.loss.algorithm == "apg" or cfg.apg.finetune:
        what = "loss.algorithm=apg" if cfg.loss.algorithm == "apg" else "apg.finetune=true"
        if cfg.env.sensor_noise > 0 or cfg.env.observation_delay > 0:
            raise RecipeError(f"{what} does not model sensor noise or delay (env.sensor_noise={cfg.env.sensor_noise}, "
                              f"env.observation_delay={cfg.env.observation_delay})")
        choice("apg.objective", cfg.apg.objective, ("log_distance", "soft_time"))
        check_init("apg.init", cfg.apg.init)
        for key in ("iterations", "batch", "horizon", "lr", "tau"):
            if not cfg.apg[key] > 0:
                raise RecipeError(f"apg.{key}={cfg.apg[key]} must be positive")
    if cfg.loss.algorithm == "shac" or cfg.shac.finetune:
        what = "loss.algorithm=shac" if cfg.loss.algorithm == "shac" else "shac.finetune=true"
        if cfg.apg.finetune and cfg.shac.finetune:
            raise RecipeError("apg.finetune=true and shac.finetune=true: choose one fine-tuning stage")
        if cfg.env.sensor_noise > 0 or cfg.env.observation_delay > 0:
            raise RecipeError(f"{what} does not model sensor noise or delay (env.sensor_noise={cfg.env.sensor_noise}, "
                              f"env.observation_delay={cfg.env.observation_delay})")
        choice("shac.reward", cfg.shac.reward, ("env", "soft_time"))
        if cfg.shac.finetune and cfg.loss.algorithm in ("apg", "shac"):
            raise RecipeError(f"shac.finetune=true fine-tunes a DDPG, TD3 or distilled actor; with loss.algorithm="
                              f"{cfg.loss.algorithm} it has nothing to fine-tune")
        if cfg.shac.reward == "soft_time" and not cfg.apg.tau > 0:
            raise RecipeError(f"apg.tau={cfg.apg.tau} (soft_time's width, used by shac.reward=soft_time) must be positive")
        check_init("shac.init", cfg.shac.init)
        s = cfg.shac
        for key in ("iterations", "batch", "horizon", "actor_lr", "value_lr", "value_batch", "grad_clip"):
            if not s[key] > 0:
                raise RecipeError(f"shac.{key}={s[key]} must be positive")
        for key in ("warmup", "value_updates", "validate_every"):
            if s[key] < 0:
                raise RecipeError(f"shac.{key}={s[key]} must be >= 0")
        for key in ("gamma", "lmbda", "target_alpha"):
            if not 0 <= s[key] <= 1:
                raise RecipeError(f"shac.{key}={s[key]} must be in [0, 1]")
        if s.warmup >= s.iterations:
            raise RecipeError(f"shac.warmup={s.warmup} leaves none of shac.iterations={s.iterations} to the actor")
        if cfg.network.actor_key not in cfg.network.critic_keys:
            raise RecipeError(f"{what}: its value reads network.critic_keys={list(cfg.network.critic_keys)}, which "
                              f"must include the actor's input network.actor_key={cfg.network.actor_key!r}")
        if "fourier" in cfg.network.critic_keys:
            raise RecipeError(f"{what}: its value reads the sensors and the state, not 'fourier' (network.critic_keys)")
    choice("logger.backend", cfg.logger.backend, ("csv", "wandb", "tensorboard", "none"))
    choice("logger.wandb_mode", cfg.logger.wandb_mode, ("offline", "online", "disabled"))
    choice("network.actor_key", cfg.network.actor_key, ("observation", "state"))
    for key in cfg.network.critic_keys:
        choice("network.critic_keys", key, ("observation", "state", "fourier"))
    positive = {"env.num_envs": cfg.env.num_envs, "env.control_interval": cfg.env.control_interval,
                "env.horizon": cfg.env.horizon, "optim.batch_size": cfg.optim.batch_size,
                "collector.frames_per_batch": cfg.collector.frames_per_batch,
                "collector.total_frames": cfg.collector.total_frames, "buffer.size": cfg.buffer.size,
                "eval.n": cfg.eval.n}
    for key, value in positive.items():
        if value <= 0:
            raise RecipeError(f"{key}={value} must be positive")
    if cfg.collector.frames_per_batch % cfg.env.num_envs:
        raise RecipeError(f"collector.frames_per_batch={cfg.collector.frames_per_batch} must be a multiple of "
                          f"env.num_envs={cfg.env.num_envs}")
    workers = cfg.collector.num_workers
    if workers < 0:
        raise RecipeError(f"collector.num_workers={workers} must be >= 0")
    if workers > 0 and cfg.env.num_envs % workers:
        raise RecipeError(f"env.num_envs={cfg.env.num_envs} must be a multiple of collector.num_workers={workers}")
    for key in ("stall_factor", "stall_floor_s"):
        if not cfg.collector[key] > 0:
            raise RecipeError(f"collector.{key}={cfg.collector[key]} must be positive")
    if workers > 0 and cfg.exploration.param_noise:
        raise RecipeError(f"collector.num_workers={workers} needs exploration.param_noise=false: the parameter "
                          "noise of each plant and its adaptation live in the training process")
    for key in ("action_cost", "distance_cost"):
        if cfg.env[key] < 0:
            raise RecipeError(f"env.{key}={cfg.env[key]} must be >= 0")
    if not 0 <= cfg.env.near_target_fraction <= 1:
        raise RecipeError(f"env.near_target_fraction={cfg.env.near_target_fraction} must be in [0, 1]")
    if not 0 <= cfg.buffer.reflect <= 1:
        raise RecipeError(f"buffer.reflect={cfg.buffer.reflect} must be in [0, 1]")
    if cfg.buffer.reflect > 0 and cfg.env.system != "ks":
        raise RecipeError(f"buffer.reflect={cfg.buffer.reflect} needs env.system=ks (the reflection of the "
                          f"paper's actuators and sensors), not {cfg.env.system!r}")
    if cfg.buffer.reflect > 0 and "fourier" in cfg.network.critic_keys:
        raise RecipeError("buffer.reflect needs a critic without the 'fourier' key (only observation, state "
                          "and action are mirrored)")
    if cfg.loss.n_steps < 1:
        raise RecipeError(f"loss.n_steps={cfg.loss.n_steps} must be >= 1 (1: one-step TD targets)")
    if not 0 < cfg.loss.gamma < 1:
        raise RecipeError(f"loss.gamma={cfg.loss.gamma} must be in (0, 1)")
