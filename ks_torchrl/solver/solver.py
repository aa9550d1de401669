"""Batched pseudo-spectral solver: a PDE, a grid and a compiled time-stepping scheme."""
from __future__ import annotations

import torch

from .adjoint import AdjointRunner, DenseAdvance, DenseRollout
from .dense import DensePlan as _DensePlan, dense_steps
from .grid import SpectralGrid
from .pde import PDE, KuramotoSivashinsky, SemilinearPDE
from .schemes import SCHEMES, Scheme


class SpectralSolver:
    r"""Advance batched states of :math:`v_t = \mathcal{L}v + \mathcal{P}f(v) + g` on a periodic grid.

    States are physical point values of shape ``(*batch, N)`` on any device; ``dtype`` is
    float64 by default, float32 on request (operators are built in float64, then cast).
    The forcing ``g`` (shape broadcastable to the state) is held constant over each call of
    :meth:`step` / :meth:`advance`, as when an action is held over a control interval.

    **Mean mode.** :math:`\lambda(0) = p(0) = 0` for the PDEs here: the zero mode is neither
    damped nor driven by the nonlinearity, so any forcing with a non-zero spatial mean makes
    :math:`\bar v` drift linearly forever, a direction no equilibrium and no controller can
    undo. With ``conserve_mean=True`` (default) the solver removes the spatial mean of ``g``
    before applying it (the forcing actually applied is :math:`g - \bar g`), so
    :math:`\bar v` is conserved exactly for any actuation; with ``False`` the forcing is
    applied as given and :math:`d\bar v/dt = \bar g`.

    **Backends.** ``backend="fft"`` (default) evaluates each nonlinear term with an
    ``irfft``/``rfft`` pair. ``backend="dense"`` runs the same stage plan as dense real
    :math:`N \times N` circulant matrices in physical space (:class:`_DensePlan`): matrix
    products only, faster for small batches at :math:`N = 64`, the same result to round-off.
    ``compile=True`` (dense backend) compiles blocks of ``compile_steps`` steps with
    ``torch.compile`` (the C++ wrapper on CPU, a CUDA graph on CUDA); the first call of each
    batch shape pays the compilation.

    **Gradients.** With ``gradient="adjoint"`` (default), a call of :meth:`advance` whose state
    or forcing requires grad (and :meth:`advance_sequence`, a whole open-loop rollout) is one
    autograd node whatever the backend: the dense plan forward, keeping the stage values, and the
    hand-written reverse sweep of the same plan backward (:mod:`~ks_torchrl.solver.adjoint`),
    the exact gradient of the discrete map. ``compile_gradient=True`` compiles both sweeps once
    per batch shape. ``gradient="autograd"`` records every operation of the backend instead.
    ``gradient="checkpoint"`` is autograd through the FFT steps of each call, recomputed in the
    backward from the call's input (``torch.utils.checkpoint``): one state kept per call, not every
    stage of every step; it is what ``"adjoint"`` runs where the dense plan does not apply (a box,
    a nonlinear term that is not pointwise).
    Both can be set on a built solver (a benchmark switches paths on one plant): a new
    ``compile_gradient`` rebuilds the sweeps at the next call that differentiates.
    The states the forward computes equal the FFT backend's to round-off (tested to 1e-12 over
    tens of control steps).

    **Dealiasing.** ``dealias=True`` applies Orszag's 2/3 rule to the nonlinear term (modes
    with :math:`|n| \ge N/3` of :math:`\widehat{f(v)}` are zeroed). Off by default, as in the
    paper and in Cvitanović et al. (2010) for :math:`L = 22, N = 64`, where the spectrum has
    decayed to round-off long before :math:`N/3`.

    Examples:
        >>> import torch
        >>> solver = SpectralSolver()  # KS, L = 22, N = 64, dt = 0.05, paper's RK3 scheme
        >>> v = 0.1 * torch.randn(16, 64, dtype=torch.float64)
        >>> v = v - v.mean(-1, keepdim=True)
        >>> solver.advance(v, n_steps=10).shape
        torch.Size([16, 64])
    """

    def __init__(self, pde: PDE | None = None, L: float | tuple = 22.0, N: int | tuple = 64,
                 dt: float = 0.05, scheme: str | Scheme = "sirk3", dealias: bool = False,
                 conserve_mean: bool = True, dtype=torch.float64, device=None, backend: str = "fft",
                 compile: bool = False, compile_steps: int = 20, gradient: str = "adjoint",
                 compile_gradient: bool = False):
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; valid: {list(BACKENDS)}")
        if gradient not in GRADIENTS:
            raise ValueError(f"unknown gradient {gradient!r}; valid: {list(GRADIENTS)}")
        if not (isinstance(compile_steps, int) and compile_steps >= 1):
            raise ValueError(f"compile_steps must be a positive integer, got {compile_steps!r}")
        if isinstance(scheme, str):
            if scheme not in SCHEMES:
                raise ValueError(f"unknown scheme {scheme!r}; valid: {sorted(SCHEMES)}")
            scheme = SCHEMES[scheme]
        self.pde = pde if pde is not None else KuramotoSivashinsky()
        self.grid = SpectralGrid(L=L, N=N, dtype=dtype, device=device)
        self.dt = float(dt)
        self.scheme = scheme
        self.dealias = dealias
        self.dtype = dtype
        self.device = self.grid.device
        shape = self.grid.spectral_shape
        lam = self.pde.linear_operator(self.grid).to(torch.complex128).cpu().expand(shape)
        p = self.pde.nonlinear_multiplier(self.grid).to(torch.complex128).cpu().expand(shape)
        if dealias:
            p = p * self.grid.dealias_mask().cpu()
        self.linear_symbol = lam.to(self.device, self.grid.complex_dtype)
        self.nonlinear_symbol = p.to(self.device, self.grid.complex_dtype)
        # a scheme is compiled mode by mode: on the flattened lattice, then given its shape back
        self.plan = scheme.compile(lam.reshape(-1), p.reshape(-1), self.dt).reshape(shape).to(
            self.device, self.grid.complex_dtype)
        # the dense plan and its adjoint hold N x N matrices of a pointwise nonlinearity: lines only
        self.dense_capable = isinstance(self.pde, SemilinearPDE) and self.grid.ndim == 1
        if backend == "dense" and not self.dense_capable:
            raise ValueError(f"backend='dense' needs a SemilinearPDE on a line, got {type(self.pde).__name__} "
                             f"in {self.grid.ndim}D: use backend='fft'")
        self.conserve_mean, self.backend = conserve_mean or getattr(self.pde, "state_mean_free", False), backend
        self.compile = bool(compile)
        self.compile_steps = compile_steps
        if compile and backend != "dense":
            raise ValueError(f"compile=True needs backend='dense' (the FFT stages do not compile to a gain), "
                             f"got backend={backend!r}")
        self._dense = _DensePlan(self) if backend == "dense" else None
        self._compiled_block = None
        self.gradient = gradient
        self._adjoint = None
        self.compile_gradient = compile_gradient

    # -- gradient path ---------------------------------------------------------------------
    @property
    def compile_gradient(self) -> bool:
        """Whether the adjoint's sweeps are compiled; a new value drops the sweeps built so far."""
        return self._compile_gradient

    @compile_gradient.setter
    def compile_gradient(self, value: bool) -> None:
        value = bool(value)
        if self._adjoint is not None and value != self._compile_gradient:
            self._adjoint = None
        self._compile_gradient = value

    # -- forcing ---------------------------------------------------------------------------
    def _forcing_hat(self, g):
        if g is None:
            return None
        g_hat = self.grid.fft(torch.as_tensor(g, dtype=self.dtype, device=self.device))
        if self.conserve_mean:
            g_hat = g_hat.clone()
            g_hat[self.grid.mean_index] = 0.0
        return g_hat

    def _forcing_terms(self, g):
        g_hat = self._forcing_hat(g)
        if g_hat is None:
            return [None] * len(self.plan.stages)
        return [None if s.g_coef is None else s.g_coef * g_hat for s in self.plan.stages]

    # -- stepping ----------------------------------------------------------------------------
    def _nonlinear_hat(self, u_hat):
        return self.pde.nonlinear(u_hat, self.grid)

    def _step_hat(self, x_hat, forcing_terms):
        values = [x_hat]
        f_hat = {}
        for stage, g_term in zip(self.plan.stages, forcing_terms):
            out = g_term
            if stage.x_coef is not None:
                out = stage.x_coef * x_hat if out is None else torch.addcmul(out, stage.x_coef, x_hat)
            for j, coef in stage.f_terms:
                if j not in f_hat:
                    f_hat[j] = self._nonlinear_hat(values[j])
                out = coef * f_hat[j] if out is None else torch.addcmul(out, coef, f_hat[j])
            values.append(out)
        return values[-1]

    def _check_state(self, v):
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"state must be a torch.Tensor, got {type(v).__name__}")
        shape = self.grid.shape
        if v.shape[len(v.shape) - len(shape):] != shape or v.dim() < len(shape):
            raise ValueError(f"state must have shape (*batch, {', '.join(map(str, shape))}), got {tuple(v.shape)}")

    def step(self, v: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """One time step of ``dt`` from physical state ``v`` with forcing ``g``."""
        return self.advance(v, 1, g)

    def advance(self, v: torch.Tensor, n_steps: int, g: torch.Tensor | None = None) -> torch.Tensor:
        """``n_steps`` steps with ``g`` held; one ``rfft`` in, one ``irfft`` out (``backend="fft"``),
        or matrix products only (``backend="dense"``)."""
        self._check_state(v)
        if int(n_steps) > 0 and self._adjoint_applies(v, g):
            return self._advance_adjoint(v.to(self.dtype), int(n_steps), g)
        if self._dense is not None:
            if torch.is_grad_enabled() and not _needs_grad(v, g):
                with torch.no_grad():   # one compiled graph for inference, whatever the caller's grad mode
                    return self._advance_dense(v.to(self.dtype), int(n_steps), g)
            return self._advance_dense(v.to(self.dtype), int(n_steps), g)
        if int(n_steps) > 0 and self._checkpoint_applies(v, g):
            return torch.utils.checkpoint.checkpoint(self._advance_fft, v.to(self.dtype), int(n_steps), g,
                                                     use_reentrant=True)
        return self._advance_fft(v, int(n_steps), g)

    def _advance_fft(self, v, n_steps: int, g):
        forcing_terms = self._forcing_terms(g)
        x_hat = self.grid.fft(v.to(self.dtype))
        for _ in range(n_steps):
            x_hat = self._step_hat(x_hat, forcing_terms)
        return self.grid.ifft(x_hat)

    def _checkpoint_applies(self, v, g) -> bool:
        """Whether a call differentiates through checkpointed FFT steps (``gradient="checkpoint"``,
        or ``"adjoint"`` where the dense plan does not apply), outside ``torch.func`` transforms."""
        wanted = self.gradient == "checkpoint" or (self.gradient == "adjoint" and not self.dense_capable)
        return wanted and _reverse_mode(v, g)

    def _advance_dense(self, v, n_steps: int, g):
        with self._threads_for(v):
            return self._advance_dense_steps(v, n_steps, g)

    def _threads_for(self, v):
        """A few plants: one CPU thread (the kernels and GEMMs are too small to share; measured
        1.1-1.5x faster at batch 1-16 than two threads)."""
        single = self.device.type == "cpu" and v.numel() <= SINGLE_THREAD_ROWS * self.grid.n_points
        return _Threads(1 if single else None)

    def _adjoint_applies(self, v, g) -> bool:
        """Whether a call differentiates through the adjoint: gradients asked for, and no
        ``torch.func`` transform active (``jvp``, ``jacrev``, ``vmap`` go through autograd of
        every operation, as they need a rule the adjoint does not define)."""
        return self.gradient == "adjoint" and self.dense_capable and _reverse_mode(v, g)

    def _runner(self) -> "_ThreadedRunner":
        if self._adjoint is None:
            self._adjoint = _ThreadedRunner(AdjointRunner(self._dense or _DensePlan(self), self.compile_gradient),
                                            self)
        return self._adjoint

    def _advance_adjoint(self, v, n_steps: int, g):
        """``advance`` as one :class:`~ks_torchrl.solver.adjoint.DenseAdvance` node: the dense
        plan forward, its hand-written adjoint backward (``gradient="adjoint"``)."""
        if g is not None:
            g = torch.as_tensor(g, device=self.device).to(self.dtype)
            shape = torch.broadcast_shapes(v.shape, g.shape)
            if v.shape != shape:   # one state under several forcings
                v = v.expand(shape)
        return DenseAdvance.apply(v, g, self._runner(), n_steps)

    def advance_sequence(self, v: torch.Tensor, n_steps: int, g: torch.Tensor) -> torch.Tensor:
        """States ``(B, K + 1, *shape)``, the start first, from ``v`` ``(B, *shape)`` under the forcings ``g``
        ``(B, K, *shape)``, each held for ``n_steps`` steps: ``K`` calls of :meth:`advance`.

        With gradients (``gradient="adjoint"``) the whole sequence is one
        :class:`~ks_torchrl.solver.adjoint.DenseRollout` node."""
        self._check_state(v)
        shape = self.grid.shape
        if g.dim() != 2 + len(shape) or g.shape[0] != v.shape[0] or tuple(g.shape[2:]) != shape:
            raise ValueError(f"forcings must have shape ({v.shape[0]}, K, {', '.join(map(str, shape))}), "
                             f"got {tuple(g.shape)}")
        v, g = v.to(self.dtype), g.to(self.dtype)
        if int(n_steps) > 0 and g.shape[1] > 0 and self._adjoint_applies(v, g):
            return DenseRollout.apply(v, g, self._runner(), int(n_steps))
        states = [v]
        for k in range(g.shape[1]):
            states.append(self.advance(states[-1], n_steps, g[:, k]))
        return torch.stack(states, 1)

    def _advance_dense_steps(self, v, n_steps: int, g):
        forcing = self._dense.forcing_terms(g, v)
        k = min(self.compile_steps, n_steps)   # one compiled block per distinct length up to compile_steps
        if self.compile and n_steps >= k > 0:
            cuda = self.device.type == "cuda"
            if self._compiled_block is None:
                # CPU: Inductor's C++ wrapper calls the kernels without a Python frame per kernel (at
                # batch 1-16 the Python launches are most of the cost of a step, README
                # "Performance"). CUDA: "reduce-overhead" replays the block as a CUDA graph.
                # Static shapes: a graph per batch shape (the generic one measured 1.6x slower).
                self._compiled_block = (torch.compile(dense_steps, mode="reduce-overhead", dynamic=False) if cuda
                                        else torch.compile(dense_steps, options={"cpp_wrapper": True}, dynamic=False))
            d = self._dense
            args = (d.x_all, d.f_mats, tuple(forcing), d.layout, d.pointwise)
            for _ in range(n_steps // k):
                if cuda:
                    torch.compiler.cudagraph_mark_step_begin()
                v = self._compiled_block(v, *args, k)
                if cuda:   # a CUDA graph's output is overwritten by its next replay
                    v = v.clone()
            n_steps %= k
        return self._dense.steps(v, forcing, n_steps)

    def trajectory(self, v: torch.Tensor, n_steps: int, every: int = 1,
                   g: torch.Tensor | None = None) -> torch.Tensor:
        """States every ``every`` steps, initial state included: shape ``(n_steps // every + 1, *batch, *shape)``."""
        self._check_state(v)
        forcing_terms = self._forcing_terms(g)
        x_hat = self.grid.fft(v.to(self.dtype))
        out = [v.to(self.dtype)]
        for n in range(1, int(n_steps) + 1):
            x_hat = self._step_hat(x_hat, forcing_terms)
            if n % every == 0:
                out.append(self.grid.ifft(x_hat))
        return torch.stack(out)

    # -- continuous-time operators -----------------------------------------------------------
    def rhs(self, v: torch.Tensor, g: torch.Tensor | None = None, speed: float = 0.0) -> torch.Tensor:
        r"""Right-hand side :math:`\mathcal{L}v + \mathcal{P}f(v) + g + c\,v_x` in physical space.

        ``speed`` :math:`c` adds the advection of the frame moving with velocity :math:`c`, so a
        traveling wave :math:`v(x - ct)` has zero right-hand side in its co-moving frame.
        """
        v_hat = self.grid.fft(v.to(self.dtype))
        out = self.linear_symbol * v_hat + self.nonlinear_symbol * self._nonlinear_hat(v_hat)
        if speed:
            out = out + speed * self.grid.derivative(1).to(out) * v_hat
        g_hat = self._forcing_hat(g)
        if g_hat is not None:
            out = out + g_hat
        return self.grid.ifft(out)

    def jacobian(self, v: torch.Tensor, speed: float = 0.0) -> torch.Tensor:
        r"""Dense Jacobian :math:`J_{ij} = \partial\,\mathrm{rhs}_i / \partial v_j` at one state ``v`` (float64).

        :math:`J = \Lambda + c\,D + \mathcal{P}\,\mathrm{diag}(f'(v))`, with :math:`\Lambda, D, \mathcal{P}`
        the circulant matrices of the linear symbol, :math:`\partial_x` and the nonlinear multiplier.
        Any other PDE (a box, a nonlinear term not pointwise) is differentiated by forward-mode
        autograd through :meth:`rhs`: ``(P, P)`` over the flattened grid of ``P`` points.
        """
        grid = self.grid
        if not self.dense_capable:
            v0 = v.to(torch.float64).to(self.device).reshape(grid.shape)
            return torch.func.jacfwd(lambda u: self.rhs(u.reshape(grid.shape), speed=speed).reshape(-1))(
                v0.reshape(-1))
        lin = self.linear_symbol.to(torch.complex128)
        if speed:
            lin = lin + speed * grid.derivative(1)
        lin_m = grid.operator_matrix(lin).T
        p_m = grid.operator_matrix(self.nonlinear_symbol.to(torch.complex128)).T
        fprime = self.pde.pointwise_derivative(v.to(torch.float64).to(self.device))
        return lin_m + p_m * fprime[None, :]


def _needs_grad(v: torch.Tensor, g) -> bool:
    """Whether the state or the forcing of a call requires grad."""
    return v.requires_grad or (isinstance(g, torch.Tensor) and g.requires_grad)


def _reverse_mode(v: torch.Tensor, g) -> bool:
    """Whether a call is differentiated in reverse mode by plain autograd: gradients enabled and
    asked for, no ``torch.func`` transform active and no forward-mode tangent on the inputs."""
    return (torch.is_grad_enabled() and _needs_grad(v, g) and not torch._C._are_functorch_transforms_active()
            and not _dual(v) and not (isinstance(g, torch.Tensor) and _dual(g)))


def _dual(t: torch.Tensor) -> bool:
    """Whether ``t`` carries a forward-mode tangent (``torch.autograd.forward_ad``)."""
    return torch.autograd.forward_ad.unpack_dual(t).tangent is not None


class _Threads:
    """Run a block on ``n`` CPU threads (``None``: as set), then restore the count."""

    def __init__(self, n):
        self.n, self.before = n, None

    def __enter__(self):
        if self.n is not None and torch.get_num_threads() != self.n:
            self.before = torch.get_num_threads()
            torch.set_num_threads(self.n)

    def __exit__(self, *exc):
        if self.before is not None:
            torch.set_num_threads(self.before)


class _ThreadedRunner:
    """An :class:`~ks_torchrl.solver.adjoint.AdjointRunner` whose sweeps run on the solver's
    thread count for their batch."""

    def __init__(self, runner: AdjointRunner, solver: "SpectralSolver"):
        self.runner, self.solver = runner, solver

    def forward(self, v, g, n_steps):
        with self.solver._threads_for(v):
            return self.runner.forward(v, g, n_steps)

    def backward(self, grad_out, saved, n_steps, want_forcing):
        with self.solver._threads_for(grad_out):
            return self.runner.backward(grad_out, saved, n_steps, want_forcing)

    def chunk_for(self, batch: int) -> int:
        return self.runner.chunk_for(batch)

    def forward_chunk(self, v, g, n_steps):
        with self.solver._threads_for(v):
            return self.runner.forward_chunk(v, g, n_steps)

    def backward_chunk(self, grad_states, saved, n_steps):
        with self.solver._threads_for(grad_states[:, 0]):   # as its forward, by plants
            return self.runner.backward_chunk(grad_states, saved, n_steps)


BACKENDS = ("fft", "dense")
#: How gradients through ``advance`` are formed: the hand-written adjoint sweep, or autograd
#: through every operation of the backend.
GRADIENTS = ("adjoint", "autograd", "checkpoint")
#: Up to this many plants the compiled dense path runs on one CPU thread.
SINGLE_THREAD_ROWS = 64


def ks_solver(**kwargs) -> SpectralSolver:
    """Kuramoto-Sivashinsky solver with the paper's defaults (L = 22, N = 64, dt = 0.05, RK3).

    Examples:
        >>> solver = ks_solver(backend="dense")   # any other keyword of SpectralSolver
        >>> solver.grid.L, solver.grid.N, solver.dt, solver.backend
        (22.0, 64, 0.05, 'dense')
    """
    return SpectralSolver(pde=KuramotoSivashinsky(), **kwargs)
