"""The uncontrolled system and the code's speed: ``solutions``, ``lyapunov``, ``bench``."""
from dataclasses import dataclass

from .options import Call, Command, log, option


@dataclass
class Solutions(Command):
    """invariant solutions E1-E3, TW1, TW2: energies, speeds, residuals, eigenvalues"""

    name = "solutions"
    flags = True
    regenerate: bool = option(False, "search them from scratch and rewrite the shipped file")

    def run(self, call: Call) -> int:
        from ..solver import solutions

        if self.regenerate:
            solutions.regenerate(log=log if call.json else print)
        rows = solutions.report()
        return call.done(rows, solutions.format_table(rows))


def _schemes():
    from ..solver import SCHEMES

    return SCHEMES


@dataclass
class Lyapunov(Command):
    """leading Lyapunov exponents of the uncontrolled system (L = 22 by default, any L with --L)"""

    name = "lyapunov"
    flags = True
    n_exponents: int = option(4, "exponents computed")
    t_end: float = option(2000.0, "length of each run (time units)")
    trajectories: int = option(32, "independent runs averaged")
    seed: int = option(0, "seed of the runs' starts")
    scheme: str = option("sirk3", "time-stepping scheme of the solver", choices=_schemes)
    dt: float = option(0.05, "time step of the solver")
    L: float = option(22.0, "domain length")
    N: int = option(0, "grid points (0: the grid of the recipes' rule, about 2.9 points per unit length)")

    def run(self, call: Call) -> int:
        from ..solver import grid_points, ks_solver
        from ..solver.lyapunov import lyapunov_exponents

        if not self.L > 0:
            return call.fail(f"--L={self.L!r} must be positive")
        n = self.N or grid_points(self.L)
        solver = ks_solver(L=self.L, N=n, scheme=self.scheme, dt=self.dt)
        result = lyapunov_exponents(solver, n_exponents=self.n_exponents, t_end=self.t_end,
                                    n_trajectories=self.trajectories, seed=self.seed)
        result.update(L=self.L, N=n)
        text = "\n".join([f"Lyapunov exponents at L = {self.L:g}, N = {n}, over {result['n_trajectories']} runs of "
                          f"{result['t_end']:g} time units ({result['wall_s']:.1f} s):"]
                         + [f"  lambda_{i + 1} = {e:+.4f} +- {s:.4f}" for i, (e, s) in
                            enumerate(zip(result["exponents"], result["stderr"]))]
                         + [f"  mean energy = {result['mean_energy']:.4f}"])
        return call.done(result, text)


def _bench_suites():
    from ..analysis import bench

    return ["all", *bench.SUITES]


@dataclass
class Bench(Command):
    """throughput measurements"""

    name = "bench"
    flags = True
    suite: str = option("all", "which measurements: a suite of ks_torchrl.analysis.bench.SUITES, or all",
                        choices=_bench_suites, nargs="?")

    def run(self, call: Call) -> int:
        from ..analysis import bench

        suites = list(bench.SUITES) if self.suite == "all" else [self.suite]
        out, texts = {"machine": bench.machine()}, []
        for name in suites:
            measure, fmt = bench.SUITES[name]
            rows = measure()
            out[name] = rows
            texts.append(f"== {name}\n{fmt(rows)}")
        if call.json and len(suites) == 1:
            return call.done(out[suites[0]])
        return call.done(out, f"machine: {out['machine']}\n" + "\n".join(texts))
