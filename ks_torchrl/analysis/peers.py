"""The same workloads under exponax (JAX), for ``ks-torchrl bench`` to print beside the project's.

Optional: needs ``pip install .[peers]`` (exponax, JAX); JAX is imported only when a row is
measured. Each workload is the one the project's
bench measures, written as exponax's users write it: the ETDRK2 stepper of the conservative
Kuramoto-Sivashinsky equation (L = 22, N = 64, dt = 0.05, float64) under ``jax.jit``, ``vmap``
over the batch and ``lax.scan`` over the steps, with the actuators' forcing added after each
step (as the project's schemes add it inside the stages, at the same cost). In two dimensions
(:func:`kolmogorov_rows`), exponax's ``KolmogorovFlowVorticity`` stepper of the project's
Kolmogorov flow.
"""
from __future__ import annotations

import importlib.util

from .timing import best_rate

#: The peer's name and version as the rows report them.
PEER = "exponax"


def available() -> bool:
    """Whether exponax (and JAX) are installed here, found without importing them (JAX's threads
    started in a process that forks later can deadlock its children)."""
    return importlib.util.find_spec("exponax") is not None and importlib.util.find_spec("jax") is not None


def _setup(L: float = 22.0, N: int = 64):
    import jax
    jax.config.update("jax_enable_x64", True)
    import exponax as ex
    import jax.numpy as jnp
    stepper = ex.stepper.KuramotoSivashinskyConservative(1, L, N, 0.05, order=2)
    x = jnp.arange(64) * 22.0 / 64
    centres = jnp.array([0.0, 5.5, 11.0, 16.5])
    d = jnp.remainder(x[None, :] - centres[:, None] + 11.0, 22.0) - 11.0
    shapes = (2 * jnp.pi * 0.4) ** -0.5 * jnp.exp(-d**2 / (2 * 0.4**2))
    return jax, jnp, ex, stepper, shapes


def solver_rows(batches=(1, 16, 256, 4096), n_steps: int = 20, L: float = 22.0, N: int = 64) -> list[dict]:
    """Solver-steps/s (batch x steps / s) of ``n_steps`` steps with a held forcing, on ``N`` points of
    a domain of length ``L``."""
    jax, jnp, ex, stepper, _ = _setup(L, N)
    rows = []
    for batch in batches:
        key = jax.random.PRNGKey(0)
        u = 0.1 * jax.random.normal(key, (batch, 1, N))
        g = 0.1 * jax.random.normal(jax.random.PRNGKey(1), (batch, 1, N))

        @jax.jit
        def run(u, g):
            def body(u, _):
                return jax.vmap(stepper)(u) + 0.05 * g, None
            return jax.lax.scan(body, u, None, length=n_steps)[0]

        rate = best_rate(lambda: run(u, g).block_until_ready(), batch * n_steps, min_time=0.3)
        rows.append({"batch": batch, "peer": PEER, "steps_per_s": rate})
    return rows


def gradient_rows(batches=(1, 16, 64, 128, 256), control_steps: int = 80, interval: int = 5) -> list[dict]:
    """Forward and forward+backward solver-steps/s of the gradient workload of ``bench gradient``:
    the mean log RMS distance to a target over ``control_steps`` held actions of ``interval``
    steps each, differentiated with respect to the actions ``(B, K, 4)`` by ``jax.grad``."""
    jax, jnp, ex, stepper, shapes = _setup()
    target = jnp.zeros((1, 64))
    rows = []
    for batch in batches:
        u0 = 0.5 * jax.random.normal(jax.random.PRNGKey(0), (batch, 1, 64))
        u0 = u0 - u0.mean(-1, keepdims=True)
        actions = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (batch, control_steps, 4))

        def loss(actions):
            def control(u, a):
                g = (a @ shapes)[:, None, :]

                def step(u, _):
                    return jax.vmap(stepper)(u) + 0.05 * g, None
                u = jax.lax.scan(step, u, None, length=interval)[0]
                d = jnp.sqrt(jnp.mean((u - target) ** 2, axis=(-2, -1)))
                return u, jnp.log(d)
            _, logd = jax.lax.scan(control, u0, jnp.swapaxes(actions, 0, 1))
            return logd.mean()

        fwd, grad = jax.jit(loss), jax.jit(jax.grad(loss))
        units = batch * control_steps * interval
        rows.append({"batch": batch, "peer": PEER, "mode": "actions",
                     "fwd_steps_per_s": best_rate(lambda: fwd(actions).block_until_ready(), units, min_time=0.3),
                     "fwd_bwd_steps_per_s": best_rate(lambda: grad(actions).block_until_ready(), units,
                                                      min_time=0.3)})
    return rows


def kolmogorov_stepper(N: int, dtype: str = "float64", Re: float = 40.0, n: int = 4, dt: float = 0.01):
    """exponax's ETDRK2 stepper of the project's :class:`~ks_torchrl.solver.KolmogorovFlow` (no drag)
    on ``N x N`` points of ``[0, 2 pi)^2``, its arrays in ``dtype``. It steps exponax's state
    ``-w.T[None]`` of the project's vorticity ``w`` ``(N_y, N_x)``: its forcing varies along its
    last axis and its velocity is ``(+psi_1, -psi_0)``, so the field is transposed and negated,
    and the forcing's scale is -1 (the two agree to 1e-13 relative, tests/solver/test_kolmogorov.py)."""
    import math

    import jax
    jax.config.update("jax_enable_x64", True)
    import exponax as ex
    import jax.numpy as jnp
    stepper = ex.stepper.KolmogorovFlowVorticity(2, 2 * math.pi, N, dt, diffusivity=1.0 / Re, drag=0.0,
                                                 injection_mode=n, injection_scale=-1.0)
    if dtype == "float64":
        return stepper
    real, complex_ = {"float32": (jnp.float32, jnp.complex64)}[dtype]

    def cast(leaf):   # the stepper's operators, built in float64 under x64, cast as exponax's users do
        if isinstance(leaf, jax.Array) and jnp.issubdtype(leaf.dtype, jnp.inexact):
            return leaf.astype(complex_ if jnp.issubdtype(leaf.dtype, jnp.complexfloating) else real)
        return leaf
    return jax.tree_util.tree_map(cast, stepper)


def kolmogorov_rows(sizes=(32, 64, 128), batches=(1, 16, 64), dtype: str = "float64", n_steps: int = 20,
                    Re: float = 40.0, n: int = 4, dt: float = 0.01, min_time: float = 0.3) -> list[dict]:
    """Solver-steps/s (batch x steps / s) of ``n_steps`` steps of Kolmogorov flow
    (:func:`kolmogorov_stepper`) in ``dtype``, from a random state, for each grid and batch."""
    import jax
    import jax.numpy as jnp
    rows = []
    for N in sizes:
        stepper = kolmogorov_stepper(N, dtype, Re, n, dt)

        @jax.jit
        def run(u, stepper=stepper):
            def body(u, _):
                return jax.vmap(stepper)(u), None
            return jax.lax.scan(body, u, None, length=n_steps)[0]

        for batch in batches:
            u = jax.random.normal(jax.random.PRNGKey(batch), (batch, 1, N, N)).astype(getattr(jnp, dtype))
            if run(u).dtype != u.dtype:
                raise RuntimeError(f"exponax's stepper returned {run(u).dtype} from a {u.dtype} state")
            rate = best_rate(lambda: run(u).block_until_ready(), batch * n_steps, min_time=min_time)
            rows.append({"N": N, "batch": batch, "dtype": dtype, "peer": PEER, "steps_per_s": rate})
    return rows


if __name__ == "__main__":   # python -m ks_torchrl.analysis.peers (in an environment with exponax)
    import json
    print(json.dumps({"solver": solver_rows(), "gradient": gradient_rows(), "2d": kolmogorov_rows()}, indent=1))
