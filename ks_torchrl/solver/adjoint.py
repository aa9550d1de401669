r"""The discrete adjoint of the solver's stage plan: gradients through ``advance`` in one sweep.

Backpropagating through :meth:`~ks_torchrl.solver.SpectralSolver.advance` with autograd records
every FFT, multiply and add of every stage of every step as its own graph node; at the batch
sizes of the model-based stages (1-256 plants of 64 points) the engine's bookkeeping, not the
arithmetic, is then most of the time (``ks-torchrl bench gradient``). This module writes the
backward pass of the scheme by hand, as the exponax and JAX-CFD steppers get it from JAX's
transformation of a fused step: :class:`DenseAdvance` is one ``torch.autograd.Function`` per
call of ``advance`` (a control step), whose forward runs the steps on the dense plan (see
:class:`~ks_torchrl.solver.dense.DensePlan`) and keeps the stage values the nonlinearity read,
and whose backward is the reverse sweep of the same plan with transposed matrices.

For a stage :math:`U_i = x X_i + \sum_j f(U_j) C_{ij} + g G_i` (row vectors, :math:`U_0 = x`)
and a cotangent :math:`\bar U_s` of the step's output, the sweep visits the stages last to first:

.. math::
    \bar U_i \mathrel{+}= f'(U_i) \odot \bar F_i,\qquad
    \bar F_j \mathrel{+}= \bar U_i C_{ij}^\top,\qquad
    \bar g \mathrel{+}= \bar U_i G_i^\top,\qquad
    \bar x = \textstyle\sum_i \bar U_i X_i^\top + f'(x) \odot \bar F_0 .

First derivatives only: a backward with ``create_graph=True`` (Hessians, gradient penalties)
raises and names ``gradient="autograd"``, which gives those. It is the exact adjoint of the discrete map (checked against finite differences and against
autograd in ``tests/solver/test_adjoint.py``), so a gradient through it is the gradient of what
the forward computed. Both sweeps are functions of tensors and constants only
(:func:`dense_steps_saving`, :func:`dense_adjoint`), so ``torch.compile`` can fuse each into one
C++ call; they always run with grad mode off (inside the Function), so a compiled version never
recompiles on the grad mode.

Written here because no library offers it: torch's ``autograd.Function`` is the mechanism, and
``torch.func`` transforms would record the same per-op graph.
"""
from __future__ import annotations

import torch


def dense_stage_values(v, x_all, f_mats, forcing, layout, pointwise) -> list:
    """One step of a dense plan: the value of every stage, ``[v, U_1, ..., U_s]`` (the last is
    the new state). ``layout`` holds, per stage, whether it has a state term and the stages its
    nonlinear terms read (first two entries); ``forcing`` each stage's forcing term or ``None``."""
    n = v.shape[-1]
    xx = v @ x_all if x_all is not None else None
    values, f_cache, col = [v], {}, 0
    for stage, mats, g_term in zip(layout, f_mats, forcing):
        has_x, sources = stage[0], stage[1]
        out = g_term
        if has_x:
            part = xx[..., col * n:(col + 1) * n]
            col += 1
            out = part if out is None else out + part
        for j, mat in zip(sources, mats):
            if j not in f_cache:
                f_cache[j] = pointwise(values[j])
            prod = f_cache[j] @ mat
            out = prod if out is None else out + prod
        values.append(out)
    return values


def dense_steps_saving(v, g, x_all, f_mats, g_all, layout, pointwise, n_steps: int):
    """:func:`~ks_torchrl.solver.dense.dense_steps` with the forcing ``g`` (or ``None``) held,
    also returning every stage value the nonlinearity read, stacked ``(n_steps, n_read, *batch, N)``.

    ``g_all`` holds the forcing matrices of the stages that have one, side by side, so the
    forcing's part of every stage is one product per call."""
    n = v.shape[-1]
    reads = _read_stages(layout)
    forcing, col = [None] * len(layout), 0
    if g is not None:
        gg = g @ g_all
        for i, (_, _, has_g) in enumerate(layout):
            if has_g:
                forcing[i] = gg[..., col * n:(col + 1) * n]
                col += 1
    saved = []
    for _ in range(n_steps):
        values = dense_stage_values(v, x_all, f_mats, forcing, layout, pointwise)
        saved.append(torch.stack([values[j] for j in reads]))
        v = values[-1]
    return v, torch.stack(saved)


def dense_adjoint(grad_out, saved, x_all_t, f_mats_t, g_all_t, layout, pointwise_derivative,
                  n_steps: int, want_forcing: bool):
    """The reverse sweep: the cotangents of the state and of the held forcing from that of the
    output, with ``saved`` from :func:`dense_steps_saving` (see the module's equations)."""
    reads = _read_stages(layout)
    slot = {j: k for k, j in enumerate(reads)}
    n_stages = len(layout)
    x_stages = [i for i, (has_x, _, _) in enumerate(layout, start=1) if has_x]
    g_stages = [i for i, (_, _, has_g) in enumerate(layout, start=1) if has_g]
    g_acc = {i: None for i in g_stages}     # per stage, its cotangent summed over the steps
    lam_v = grad_out
    for step in range(n_steps - 1, -1, -1):
        values = saved[step]
        lam = [None] * (n_stages + 1)
        lam[n_stages] = lam_v
        d_f = {}
        for i in range(n_stages, 0, -1):
            if i in d_f:
                term = pointwise_derivative(values[slot[i]]) * d_f[i]
                lam[i] = term if lam[i] is None else lam[i] + term
            li = lam[i]
            if li is None:
                continue
            for j, mat_t in zip(layout[i - 1][1], f_mats_t[i - 1]):
                prod = li @ mat_t
                d_f[j] = prod if j not in d_f else d_f[j] + prod
            if want_forcing and i in g_acc:
                g_acc[i] = li if g_acc[i] is None else g_acc[i] + li
        new = None
        if x_all_t is not None:
            new = _side_by_side([lam[i] for i in x_stages], grad_out) @ x_all_t
        if 0 in d_f:
            term = pointwise_derivative(values[slot[0]]) * d_f[0]
            new = term if new is None else new + term
        lam_v = new if new is not None else torch.zeros_like(grad_out)
    grad_g = None
    if want_forcing:
        grad_g = (_side_by_side([g_acc[i] for i in g_stages], grad_out) @ g_all_t if g_stages
                  else torch.zeros_like(grad_out))
    return lam_v, grad_g


def dense_chunk_saving(v, g, x_all, f_mats, g_all, layout, pointwise, n_steps: int):
    """``m = g.shape[1]`` control intervals in one call: :func:`dense_steps_saving` under each
    forcing ``g[:, k]`` in turn. Returns the states after each ``(B, m, N)`` and the saved stage
    values ``(m, n_steps, n_read, B, N)``."""
    states, saved = [], []
    for k in range(g.shape[1]):
        v, s = dense_steps_saving(v, g[:, k], x_all, f_mats, g_all, layout, pointwise, n_steps)
        states.append(v)
        saved.append(s)
    return torch.stack(states, 1), torch.stack(saved)


def dense_chunk_adjoint(grad_states, saved, x_all_t, f_mats_t, g_all_t, layout, pointwise_derivative,
                        n_steps: int):
    """The reverse of :func:`dense_chunk_saving`: from the cotangents of its states ``(B, m, N)``,
    those of its start and of its forcings ``(B, m, N)``."""
    m = grad_states.shape[1]
    lam = grad_states[:, m - 1]
    grads_g = [None] * m
    for k in range(m - 1, -1, -1):
        lam, grads_g[k] = dense_adjoint(lam, saved[k], x_all_t, f_mats_t, g_all_t, layout, pointwise_derivative,
                                        n_steps, True)
        if k > 0:
            lam = lam + grad_states[:, k - 1]
    return lam, torch.stack(grads_g, 1)


def _side_by_side(parts, like):
    parts = [torch.zeros_like(like) if p is None else p for p in parts]
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


def _first_order_only() -> None:
    if torch.is_grad_enabled():   # a backward with create_graph=True
        raise RuntimeError("the solver's adjoint gives first derivatives only (a backward with create_graph=True "
                           "asked for more); build the solver with gradient='autograd' for higher derivatives")


def _read_stages(layout) -> tuple:
    """The stage indices (0: the step's input) whose value the nonlinearity reads, sorted."""
    return tuple(sorted({j for _, sources, _ in layout for j in sources}))


class DenseAdvance(torch.autograd.Function):
    """``advance(v, n_steps, g)`` on a dense plan, with the hand-written adjoint as its backward.

    ``runner`` is the solver's :class:`AdjointRunner` (the plan, and the eager or compiled
    sweeps). The forcing ``g`` may be ``None`` (unforced) or broadcast against ``v``.
    """

    @staticmethod
    def forward(ctx, v, g, runner, n_steps):
        out, saved = runner.forward(v, g, n_steps)
        ctx.runner, ctx.n_steps = runner, n_steps
        ctx.g_shape = None if g is None else g.shape
        ctx.save_for_backward(saved)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        _first_order_only()
        (saved,) = ctx.saved_tensors
        want_g = ctx.g_shape is not None and ctx.needs_input_grad[1]
        grad_v, grad_g = ctx.runner.backward(grad_out.contiguous(), saved, ctx.n_steps, want_g)
        if want_g and grad_g.shape != ctx.g_shape:
            grad_g = grad_g.sum_to_size(ctx.g_shape)
        return (grad_v if ctx.needs_input_grad[0] else None), grad_g, None, None


class DenseRollout(torch.autograd.Function):
    """``K`` calls of ``advance(v, n_steps, g[:, k])`` in a row, as one graph node: the states
    ``(B, K + 1, N)`` (the start first) from the start ``v`` ``(B, N)`` and the forcings ``g``
    ``(B, K, N)`` held over each call. The runner takes ``runner.chunk_for(B)`` control intervals
    per call of a sweep (fewer calls, less per-call overhead when compiled). Its backward runs the
    reverse sweeps last to first, adding each state's own cotangent on the way (an open-loop
    rollout, as the optimiser and the MPC differentiate it, has no per-step autograd
    bookkeeping at all)."""

    @staticmethod
    def forward(ctx, v, g, runner, n_steps):
        states, saved, k, K = [v[:, None]], [], 0, g.shape[1]
        chunk = runner.chunk_for(v.shape[0])
        while k < K:
            m = min(chunk, K - k)
            out, s = runner.forward_chunk(states[-1][:, -1], g[:, k:k + m], n_steps)
            states.append(out)
            saved.append(s)
            k += m
        ctx.runner, ctx.n_steps = runner, n_steps
        ctx.save_for_backward(*saved)
        return torch.cat(states, 1)

    @staticmethod
    def backward(ctx, grad_states):
        _first_order_only()
        saved = ctx.saved_tensors
        lam, grads_g, end = None, [], grad_states.shape[1]
        for s in reversed(saved):
            m = s.shape[0]
            g_out = grad_states[:, end - m:end].clone()
            if lam is not None:
                g_out[:, -1] += lam
            lam, grad_g = ctx.runner.backward_chunk(g_out.contiguous(), s, ctx.n_steps)
            grads_g.append(grad_g)
            end -= m
        lam = lam + grad_states[:, 0]
        grad_g = torch.cat(grads_g[::-1], 1) if ctx.needs_input_grad[1] else None
        return (lam if ctx.needs_input_grad[0] else None), grad_g, None, None


class AdjointRunner:
    """The forward and reverse sweeps of one dense plan, eager or compiled.

    ``compile=True`` compiles each sweep once per batch shape and number of steps with
    Inductor's C++ wrapper (static shapes, as the solver's compiled blocks), so a control step's
    forward and its backward are one call each without Python between the kernels.
    """

    #: Control intervals per call of a rollout's sweeps, up to :attr:`chunk_rows` plants (one
    #: above). Measured, compiled, K = 80, 2-core AMD EPYC, fwd+bwd solver-steps/s, chunk 1 against
    #: 4, interleaved: B = 16 6.3-8.6e4 against 8.3-11.2e4; B = 64 1.46-1.54e5 against
    #: 1.23-1.58e5; B = 128 1.51-1.84e5 against 1.54-2.05e5. The per-call overhead matters only
    #: at small batches, and a chunk of 4 compiles in about 40 s against 11-17 s.
    chunk = 4
    chunk_rows = 32

    def __init__(self, plan, compile: bool = False):
        self.plan = plan
        self.compile = bool(compile)
        sweeps = (dense_steps_saving, dense_adjoint, dense_chunk_saving, dense_chunk_adjoint)
        if self.compile:
            opts = {"cpp_wrapper": True}
            sweeps = tuple(torch.compile(f, options=opts, dynamic=False) for f in sweeps)
        self._fwd, self._bwd, self._fwd_chunk, self._bwd_chunk = sweeps

    def forward(self, v, g, n_steps: int):
        p = self.plan
        # detached: a compiled sweep is guarded on requires_grad, which is off inside the Function
        g = None if g is None else g.detach().expand_as(v).contiguous()
        return self._fwd(v.detach(), g, p.x_all, p.f_mats, p.g_all, p.adjoint_layout, p.pointwise, n_steps)

    def backward(self, grad_out, saved, n_steps: int, want_forcing: bool):
        p = self.plan
        return self._bwd(grad_out, saved, p.x_all_t, p.f_mats_t, p.g_all_t, p.adjoint_layout,
                         p.pointwise_derivative, n_steps, want_forcing)

    def chunk_for(self, batch: int) -> int:
        return self.chunk if batch <= self.chunk_rows else 1

    def forward_chunk(self, v, g, n_steps: int):
        p = self.plan
        return self._fwd_chunk(v.detach().contiguous(), g.detach().contiguous(), p.x_all, p.f_mats, p.g_all,
                               p.adjoint_layout, p.pointwise, n_steps)

    def backward_chunk(self, grad_states, saved, n_steps: int):
        p = self.plan
        return self._bwd_chunk(grad_states, saved, p.x_all_t, p.f_mats_t, p.g_all_t, p.adjoint_layout,
                               p.pointwise_derivative, n_steps)


__all__ = ["AdjointRunner", "DenseAdvance", "DenseRollout", "dense_stage_values", "dense_adjoint", "dense_steps_saving"]
