"""Command line: ``ks-torchrl <command> [options]``; every command that reports numbers takes ``--json``.

Each command is a dataclass of its options (:mod:`ks_torchrl.cli.options`): ``ks-torchrl <command>
--help`` lists them with their defaults.
"""
import argparse
import sys

from .evaluate import Evaluate, Figures, Readout
from .options import OptionError, add_command, parse
from .references import Feedback, Mpc, Optimal, Reference
from .runs import Convert, Recipe, Report, Sweep, Train
from .system import Bench, Lyapunov, Solutions

#: The commands, in the order of ``ks-torchrl --help``.
COMMANDS = (Solutions, Lyapunov, Bench, Train, Convert, Recipe, Evaluate, Optimal, Mpc, Feedback, Reference, Sweep,
            Report, Readout, Figures)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ks-torchrl", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        add_command(sub, command)
    return parser


def _quiet_torchrl() -> None:
    """TorchRL logs at INFO level to stdout; keep stdout for results (one JSON document with --json)."""
    import logging
    import os

    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    import torchrl  # noqa: F401  (configures its logger on import)

    for handler in logging.getLogger("torchrl").handlers:
        if type(handler) is logging.StreamHandler and handler.stream in (sys.stdout, sys.__stdout__):
            handler.setStream(sys.__stderr__)


def _quiet_startup() -> None:
    """Silence two start-up messages that say nothing about the run, each at its source:

    * tensordict reads ``torch._dynamo.config.inline_inbuilt_nn_modules`` while a compiled loss is
      traced, and torch answers with a FutureWarning that the flag is deprecated (it is always on);
    * ``torch.utils.cpp_extension``, imported by the compiler, logs "No CUDA runtime is found, using
      CUDA_HOME=..." on a CPU-only machine where a CUDA toolkit is installed.

    Every other warning and log line is kept.
    """
    import logging
    import warnings

    warnings.filterwarnings("ignore", message=r"torch\._dynamo\.config\.inline_inbuilt_nn_modules is deprecated",
                            category=FutureWarning)
    logger = logging.getLogger("torch.utils.cpp_extension")
    if not any(isinstance(f, _NoCudaRuntimeFilter) for f in logger.filters):
        logger.addFilter(_NoCudaRuntimeFilter())


class _NoCudaRuntimeFilter:
    """Drops ``torch.utils.cpp_extension``'s "No CUDA runtime is found" record (see :func:`_quiet_startup`)."""

    def filter(self, record) -> bool:
        return not str(record.msg).startswith("No CUDA runtime is found")


def main(argv=None) -> int:
    from ..pipeline.faults import die_with_parent

    die_with_parent()   # a training started by a sweep's trial ends with its Ray worker
    _quiet_startup()
    _quiet_torchrl()
    args = build_parser().parse_args(argv)
    try:
        options, call = parse(args)
    except OptionError as err:
        print(f"ks-torchrl {args.command}: {err}", file=sys.stderr)
        return 2
    return options.run(call)
