r"""The discrete adjoint of the solver's stage plan: gradients through ``advance`` in one sweep.

Backpropagating through :meth:`~ks_torchrl.solver.SpectralSolver.advance` with autograd records
every FFT, multiply and add of every stage of every step as its own graph node; at the batch
sizes of the model-based stages (1-256 plants of 64 points) the engine's bookkeeping, not the
arithmetic, is then most of the time (``ks-torchrl bench gradient``). This module writes the
backward pass of the scheme by hand, as the exponax and JAX-CFD steppers get it from JAX's
transformation of a fused step: :class:`DenseAdvance` is one ``torch.autograd.Function`` per
call of ``advance`` (a control step), whose forward runs the steps on the dense plan (see
:class:`~ks_torchrl.solver.solver._DensePlan`) and keeps the stage values the nonlinearity read,
and whose backward is the reverse sweep of the same plan with transposed matrices.

For a stage :math:`U_i = x X_i + \sum_j f(U_j) C_{ij} + g G_i` (row vectors, :math:`U_0 = x`)
and a cotangent :math:`\bar U_s` of the step's output, the sweep visits the stages last to first:

.. math::
    \bar U_i \mathrel{+}= f'(U_i) \odot \bar F_i,\qquad
    \bar F_j \mathrel{+}= \bar U_i C_{ij}^\top,\qquad
    \bar g \mathrel{+}= \bar U_i G_i^\top,\qquad
    \bar x = \textstyle\sum_i \bar U_i X_i^\top + f'(x) \odot \bar F_0 .

It is the exact adjoint of the discrete map (checked against finite differences and against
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


def dense_steps_saving(v, g, x_all, f_mats, g_all, layout, pointwise, n_steps: int):
    """:func:`~ks_torchrl.solver.solver.dense_steps` with the forcing ``g`` (or ``None``) held,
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
        xx = v @ x_all if x_all is not None else None
        values, f_cache, col = [v], {}, 0
        for (has_x, sources, _), mats, g_term in zip(layout, f_mats, forcing):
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


def _side_by_side(parts, like):
    parts = [torch.zeros_like(like) if p is None else p for p in parts]
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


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
        (saved,) = ctx.saved_tensors
        want_g = ctx.g_shape is not None and ctx.needs_input_grad[1]
        grad_v, grad_g = ctx.runner.backward(grad_out.contiguous(), saved, ctx.n_steps, want_g)
        if want_g and grad_g.shape != ctx.g_shape:
            grad_g = grad_g.sum_to_size(ctx.g_shape)
        return (grad_v if ctx.needs_input_grad[0] else None), grad_g, None, None


class DenseRollout(torch.autograd.Function):
    """``K`` calls of ``advance(v, n_steps, g[:, k])`` in a row, as one graph node: the states
    ``(B, K + 1, N)`` (the start first) from the start ``v`` ``(B, N)`` and the forcings ``g``
    ``(B, K, N)`` held over each call. Its backward runs the reverse sweeps of the ``K`` calls
    last to first, adding each state's own cotangent on the way (an open-loop rollout, as the
    optimiser and the MPC differentiate it, has no per-step autograd bookkeeping at all)."""

    @staticmethod
    def forward(ctx, v, g, runner, n_steps):
        states, saved = [v], []
        for k in range(g.shape[1]):
            v, s = runner.forward(v, g[:, k], n_steps)
            states.append(v)
            saved.append(s)
        ctx.runner, ctx.n_steps = runner, n_steps
        ctx.save_for_backward(*saved)
        return torch.stack(states, 1)

    @staticmethod
    def backward(ctx, grad_states):
        saved = ctx.saved_tensors
        want_g = ctx.needs_input_grad[1]
        lam = grad_states[:, -1].contiguous()
        grads_g = [None] * len(saved)
        for k in range(len(saved) - 1, -1, -1):
            lam, grads_g[k] = ctx.runner.backward(lam, saved[k], ctx.n_steps, want_g)
            lam = lam + grad_states[:, k]
        grad_g = torch.stack(grads_g, 1) if want_g else None
        return (lam if ctx.needs_input_grad[0] else None), grad_g, None, None


class AdjointRunner:
    """The forward and reverse sweeps of one dense plan, eager or compiled.

    ``compile=True`` compiles each sweep once per batch shape and number of steps with
    Inductor's C++ wrapper (static shapes, as the solver's compiled blocks), so a control step's
    forward and its backward are one call each without Python between the kernels.
    """

    def __init__(self, plan, compile: bool = False):
        self.plan = plan
        self.compile = bool(compile)
        if self.compile:
            opts = {"cpp_wrapper": True}
            self._fwd = torch.compile(dense_steps_saving, options=opts, dynamic=False)
            self._bwd = torch.compile(dense_adjoint, options=opts, dynamic=False)
        else:
            self._fwd, self._bwd = dense_steps_saving, dense_adjoint

    def forward(self, v, g, n_steps: int):
        p = self.plan
        # detached: a compiled sweep is guarded on requires_grad, which is off inside the Function
        g = None if g is None else g.detach().expand_as(v).contiguous()
        return self._fwd(v.detach(), g, p.x_all, p.f_mats, p.g_all, p.adjoint_layout, p.pointwise, n_steps)

    def backward(self, grad_out, saved, n_steps: int, want_forcing: bool):
        p = self.plan
        return self._bwd(grad_out, saved, p.x_all_t, p.f_mats_t, p.g_all_t, p.adjoint_layout,
                         p.pointwise_derivative, n_steps, want_forcing)


__all__ = ["AdjointRunner", "DenseAdvance", "DenseRollout", "dense_adjoint", "dense_steps_saving"]
