r"""Time-stepping schemes for :math:`v_t = \lambda v + p\,\widehat{f(v)} + \hat g` in Fourier space.

Every scheme here treats the linear part (diagonal in Fourier space) implicitly or exactly and
the nonlinear term and the forcing explicitly. Each stage value is therefore a *linear*
combination, with diagonal (per-wavenumber) coefficients, of three kinds of term:
the state :math:`\hat v^n` (key ``"x"``), the transformed nonlinearity :math:`\hat F_j =
\widehat{f(U_j)}` of an earlier stage ``j`` (key ``("f", j)``, with stage 0 the state itself) and
the forcing :math:`\hat g` (key ``"g"``). A scheme is written once in its own algebra
(:class:`Combination` objects) and compiled into a :class:`StagePlan`: per stage, the list of
non-zero coefficient multipliers. The solver executes a plan with one ``irfft``/``rfft`` pair per
nonlinear evaluation and fused multiply-adds, whatever the scheme.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch


class Combination:
    """Linear combination ``sum_key coef[key] * term[key]`` with per-wavenumber coefficients."""

    def __init__(self, terms: dict | None = None):
        self.terms = dict(terms or {})

    @classmethod
    def term(cls, key, n_modes: int) -> "Combination":
        return cls({key: torch.ones(n_modes, dtype=torch.complex128)})

    def __add__(self, other: "Combination") -> "Combination":
        out = dict(self.terms)
        for key, coef in other.terms.items():
            out[key] = out[key] + coef if key in out else coef
        return Combination(out)

    def __sub__(self, other: "Combination") -> "Combination":
        return self + (-1.0) * other

    def __rmul__(self, factor) -> "Combination":
        return Combination({key: factor * coef for key, coef in self.terms.items()})

    __mul__ = __rmul__


@dataclass
class Stage:
    """One stage: ``U = x_coef * X + sum_j coef_j * F_j + g_coef * G`` (absent terms are ``None``)."""

    x_coef: torch.Tensor | None
    f_terms: list  # [(j, coef)]
    g_coef: torch.Tensor | None


class StagePlan:
    """Compiled scheme: the stages in order; the last stage's value is the new state."""

    def __init__(self, stages: list[Combination]):
        self.stages = []
        for comb in stages:
            nonzero = {k: c for k, c in comb.terms.items() if bool(torch.any(c != 0))}
            f_terms = sorted((k[1], c) for k, c in nonzero.items() if isinstance(k, tuple))
            self.stages.append(Stage(nonzero.get("x"), f_terms, nonzero.get("g")))

    def reshape(self, shape) -> "StagePlan":
        """The plan with every coefficient reshaped to ``shape`` (a scheme compiles on the flattened lattice)."""
        def cast(c):
            return None if c is None else c.reshape(shape)

        plan = StagePlan.__new__(StagePlan)
        plan.stages = [Stage(cast(s.x_coef), [(j, cast(c)) for j, c in s.f_terms], cast(s.g_coef))
                       for s in self.stages]
        return plan

    def to(self, device, dtype) -> "StagePlan":
        def cast(c):
            return None if c is None else c.to(device=device, dtype=dtype)

        plan = StagePlan.__new__(StagePlan)
        plan.stages = [Stage(cast(s.x_coef), [(j, cast(c)) for j, c in s.f_terms], cast(s.g_coef))
                       for s in self.stages]
        return plan


class Scheme:
    """A time-stepping scheme: ``compile(lam, p, dt)`` returns its :class:`StagePlan`.

    ``lam`` is the linear symbol and ``p`` the nonlinear multiplier (complex128, per mode).
    ``design_order`` is the order the scheme is built for; ``published_order`` the order its
    source claims, where that differs.
    """

    name: str = ""
    design_order: int = 0

    def compile(self, lam: torch.Tensor, p: torch.Tensor, dt: float) -> StagePlan:  # pragma: no cover
        raise NotImplementedError


class IMEXRungeKutta(Scheme):
    r"""Implicit-explicit Runge-Kutta scheme given by two lower-triangular tableaux.

    With :math:`U_0 = \hat v^n`, stage :math:`i = 1..s` solves

    .. math:: U_i = U_0 + \Delta t \sum_{j<i} e_{ij}\,(p \hat F_j + \hat g)
              + \Delta t \sum_{j \le i} a_{ij}\, \lambda U_j ,

    i.e. :math:`U_i = (1 - \Delta t\, a_{ii}\lambda)^{-1}[\dots]` mode by mode, and
    :math:`\hat v^{n+1} = U_s` (both tableaux used here are stiffly accurate).
    """

    def __init__(self, name: str, explicit: list[list[float]], implicit: list[list[float]],
                 design_order: int, published_order: int | None = None):
        if len(explicit) != len(implicit):
            raise ValueError("explicit and implicit tableaux need the same number of stages")
        self.name = name
        self.explicit = explicit
        self.implicit = implicit
        self.design_order = design_order
        self.published_order = published_order or design_order

    def compile(self, lam, p, dt):
        n = lam.shape[0]
        x = Combination.term("x", n)
        g = Combination.term("g", n)
        stages = [x]
        for i, (e_row, a_row) in enumerate(zip(self.explicit, self.implicit), start=1):
            acc = x
            for j in range(i):
                if j < len(e_row) and e_row[j] != 0:
                    acc = acc + (dt * e_row[j]) * (p * Combination.term(("f", j), n) + g)
                if j < len(a_row) and a_row[j] != 0:
                    acc = acc + (dt * a_row[j] * lam) * stages[j]
            a_ii = a_row[i] if i < len(a_row) else 0.0
            stages.append((1.0 / (1.0 - dt * a_ii * lam)) * acc)
        return StagePlan(stages[1:])


# Kar (2006), Mon. Wea. Rev. 134, 2916: a three-step explicit Runge-Kutta for the nonlinear
# terms (step fractions 1/3, 1/2, 1 of Wicker & Skamarock 2002) with the linear terms treated
# by the trapezoidal rule over each step, U_i = U_0 + c_i dt [N(U_{i-1}) + lam (U_i + U_0) / 2].
# This is the "third-order semi-implicit Runge-Kutta" the paper cites. It is second order:
# its last step is the Crank-Nicolson rule over the full step (second order for the linear
# part), and the 1/3-1/2-1 explicit sequence is third order only for linear problems.
KAR_SIRK3 = IMEXRungeKutta(
    "sirk3",
    explicit=[[1 / 3], [0.0, 1 / 2], [0.0, 0.0, 1.0]],
    implicit=[[1 / 6, 1 / 6], [1 / 4, 0.0, 1 / 4], [1 / 2, 0.0, 0.0, 1 / 2]],
    design_order=2,
    published_order=3,
)

# Ascher, Ruuth & Spiteri (1997), Appl. Numer. Math. 25, 151, scheme (4,4,3): L-stable,
# stiffly accurate, third order for the coupled IMEX problem. A genuinely third-order
# semi-implicit Runge-Kutta for users who need one.
#
# Stiff modes: Kar's scheme is A-stable but not L-stable. For the linear part alone one step
# multiplies mode q by (1 + a/2) / (1 - a/2), a = dt * lambda(q), which tends to -1 as
# a -> -infinity: at N = 64, dt = 0.05 the grid-scale modes (a ~ -350) flip sign every step and
# lose only about 1 % of their amplitude per step. Grid-scale noise in an initial condition
# (E0 + 1e-4 white noise, as in the paper) therefore takes a few hundred steps to disappear,
# where ARS443 (L-stable) and ETDRK4 (exact linear propagator) remove it at once.
ARS443 = IMEXRungeKutta(
    "ars443",
    explicit=[[1 / 2], [11 / 18, 1 / 18], [5 / 6, -5 / 6, 1 / 2], [1 / 4, 7 / 4, 3 / 4, -7 / 4]],
    implicit=[[0.0, 1 / 2], [0.0, 1 / 6, 1 / 2], [0.0, -1 / 2, 1 / 2, 1 / 2],
              [0.0, 3 / 2, -3 / 2, 1 / 2, 1 / 2]],
    design_order=3,
)


def contour(lam: torch.Tensor, h: float, m: int) -> torch.Tensor:
    """``(n_modes, m)`` points of the circle of radius 1 around each :math:`\lambda h` (Kassam &
    Trefethen 2005): the means over them of the ETD coefficients' closed forms avoid their
    cancellation for small :math:`|\lambda h|`."""
    r = torch.exp(1j * math.pi * (torch.arange(1, m + 1, dtype=torch.float64) - 0.5) / m)
    return h * lam[:, None] + r[None, :]


class ETDRK4(Scheme):
    r"""Exponential time differencing RK4 of Cox & Matthews (2002), in the form of Kassam &
    Trefethen (2005), SIAM J. Sci. Comput. 26, 1214.

    With :math:`E = e^{\lambda h}`, :math:`E_2 = e^{\lambda h/2}` and :math:`N(u) = p\hat F(u) + \hat g`:

    .. math::
        a = E_2 v + Q N(v),\quad b = E_2 v + Q N(a),\quad c = E_2 a + Q (2N(b) - N(v)),\\
        v^{n+1} = E v + f_1 N(v) + 2 f_2 (N(a) + N(b)) + f_3 N(c).

    :math:`Q, f_1, f_2, f_3` are computed once, at compile time, as means over ``n_contour``
    points of a circle of radius 1 around each :math:`\lambda h` in the complex plane, which
    avoids the cancellation of their closed forms for small :math:`|\lambda h|`.
    """

    name = "etdrk4"
    design_order = 4
    published_order = 4

    def __init__(self, n_contour: int = 64):
        self.n_contour = n_contour

    def coefficients(self, lam: torch.Tensor, h: float):
        lr = contour(lam, h, self.n_contour)
        exp_lr = torch.exp(lr)
        q = h * torch.mean((torch.exp(lr / 2) - 1) / lr, dim=1)
        f1 = h * torch.mean((-4 - lr + exp_lr * (4 - 3 * lr + lr**2)) / lr**3, dim=1)
        f2 = h * torch.mean((2 + lr + exp_lr * (-2 + lr)) / lr**3, dim=1)
        f3 = h * torch.mean((-4 - 3 * lr - lr**2 + exp_lr * (4 - lr)) / lr**3, dim=1)
        if torch.all(lam.imag == 0):  # real symbol: the coefficients are real
            q, f1, f2, f3 = (c.real.to(torch.complex128) for c in (q, f1, f2, f3))
        return torch.exp(lam * h), torch.exp(lam * h / 2), q, f1, f2, f3

    def compile(self, lam, p, dt):
        n = lam.shape[0]
        e, e2, q, f1, f2, f3 = self.coefficients(lam, dt)
        x = Combination.term("x", n)
        g = Combination.term("g", n)

        def nonlinear(j):
            return p * Combination.term(("f", j), n) + g

        a = e2 * x + q * nonlinear(0)
        b = e2 * x + q * nonlinear(1)
        c = e2 * a + q * (2.0 * nonlinear(2) - nonlinear(0))
        new = e * x + f1 * nonlinear(0) + 2.0 * f2 * (nonlinear(1) + nonlinear(2)) + f3 * nonlinear(3)
        return StagePlan([a, b, c, new])


class ETDRK2(Scheme):
    r"""Exponential time differencing RK2 of Cox & Matthews (2002), the scheme of exponax's
    steppers at ``order=2``, with :math:`E = e^{\lambda h}` and :math:`N(u) = p\hat F(u) + \hat g`:

    .. math::
        a = E v + h\varphi_1(\lambda h) N(v),\qquad
        v^{n+1} = a + h\varphi_2(\lambda h)\,(N(a) - N(v)),

    :math:`\varphi_1(z) = (e^z - 1)/z`, :math:`\varphi_2(z) = (e^z - 1 - z)/z^2`, computed as means
    over ``n_contour`` points of a circle of radius 1 around each :math:`\lambda h` (as
    :class:`ETDRK4`). A steady state :math:`\lambda v + N(v) = 0` is a fixed point of the step.
    """

    name = "etdrk2"
    design_order = 2
    published_order = 2

    def __init__(self, n_contour: int = 64):
        self.n_contour = n_contour

    def coefficients(self, lam: torch.Tensor, h: float):
        lr = contour(lam, h, self.n_contour)
        exp_lr = torch.exp(lr)
        phi1 = h * torch.mean((exp_lr - 1) / lr, dim=1)
        phi2 = h * torch.mean((exp_lr - 1 - lr) / lr**2, dim=1)
        if torch.all(lam.imag == 0):
            phi1, phi2 = phi1.real.to(torch.complex128), phi2.real.to(torch.complex128)
        return torch.exp(lam * h), phi1, phi2

    def compile(self, lam, p, dt):
        n = lam.shape[0]
        e, phi1, phi2 = self.coefficients(lam, dt)
        x = Combination.term("x", n)
        g = Combination.term("g", n)
        a = e * x + phi1 * (p * Combination.term(("f", 0), n) + g)
        new = a + (phi2 * p) * (Combination.term(("f", 1), n) - Combination.term(("f", 0), n))
        return StagePlan([a, new])


SCHEMES = {"sirk3": KAR_SIRK3, "ars443": ARS443, "etdrk4": ETDRK4(), "etdrk2": ETDRK2()}
