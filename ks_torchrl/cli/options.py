"""Each command's options as one dataclass: typed fields, their defaults and help.

A command is a dataclass with a :meth:`Command.run` method. Its fields are the command's options,
each made by :func:`option` (default, help line, and optionally a metavar and the valid values).
The options of most commands are ``key=value`` words: :func:`parse_words` sets them on the
dataclass through OmegaConf's structured configs (the value converted to the field's type), and
hands the other words to the command (recipe overrides, paths) or refuses them. A few commands
take ``--flags`` instead (``solutions``, ``lyapunov``, ``bench``, ``convert``): :func:`add_command`
makes them argparse options of the same fields. ``ks-torchrl <command> --help`` lists either kind
with its help and default, from the dataclass.

A bad value is an :class:`OptionError` whose one-line message names the key and the value.
"""
import argparse
import dataclasses
import json
import shutil
import sys
import textwrap
import typing
from dataclasses import MISSING
from typing import ClassVar, NamedTuple


class OptionError(ValueError):
    """A value that an option does not take; the message names the key and the value."""


def option(default=MISSING, help: str = "", *, metavar: str = "", choices=(), nargs: str | None = None):
    """A field of a command's options. ``default``: ``MISSING`` for a required key; ``None`` for a
    key whose default is decided where it is used (``help`` then says what it is). ``choices``: the
    valid values, or a function that returns them (imported only when the key is checked).
    ``nargs``: the key is a positional argument of a command with ``--flags`` (argparse's nargs)."""
    return dataclasses.field(default=default, metadata={"help": help, "metavar": metavar, "choices": choices,
                                                        "nargs": nargs})


class _LazyChoices:
    """Valid values computed on first use (argparse checks ``in`` and lists them in its message)."""

    def __init__(self, make):
        self.make, self.values = make, None

    def _all(self):
        if self.values is None:
            self.values = tuple(self.make())
        return self.values

    def __contains__(self, value):
        return value in self._all()

    def __iter__(self):
        return iter(self._all())


def _choices(f: dataclasses.Field):
    choices = f.metadata.get("choices", ())
    return _LazyChoices(choices) if callable(choices) else choices


def _one_line(err) -> str:
    """An error message on one line: OmegaConf's add lines of context (``full_key: ...``,
    ``object_type=...``) that repeat the key the message names; they are left out."""
    lines = [line.strip() for line in str(err).splitlines()]
    return "; ".join(line for line in lines
                     if line and not line.startswith(("full_key:", "reference_type=", "object_type=")))


class Call(NamedTuple):
    """What a command's :meth:`~Command.run` gets besides its options."""

    name: str          # the command: "evaluate"
    words: list        # its words as given
    rest: list         # the words that are not its options: recipe overrides, paths
    json: bool         # --json: print the result as one JSON document

    def line(self, with_json: bool = True) -> str:
        """The command line as typed (recorded in results that say how they were made)."""
        return " ".join(["ks-torchrl", self.name, *self.words] + (["--json"] if with_json and self.json else []))

    def fail(self, err) -> int:
        """Exit status 2 after ``err`` on one line of stderr: ``ks-torchrl <command>: <message>``."""
        print(f"ks-torchrl {self.name}: {_one_line(err)}", file=sys.stderr)
        return 2

    def done(self, result, text: str | None = None) -> int:
        """Exit status 0 after ``result`` on stdout: as JSON with ``--json``, else ``text`` (or ``result``)."""
        if self.json:
            json.dump(result, sys.stdout, indent=1)
            sys.stdout.write("\n")
        else:
            print(text if text is not None else result)
        return 0


def log(*args) -> None:
    """A progress line on stderr (stdout holds the result)."""
    print(*args, file=sys.stderr, flush=True)


class Command:
    """Base of the commands: a dataclass subclass is one command, its fields its options.

    ``name``: the command's word. ``rest``: what the words that are not options are (shown in
    ``--help``), or ``""`` when there are none. ``leading``: keys set by leading words without
    ``=`` (``ks-torchrl recipe E3`` for ``recipe=E3``). ``flags``: options are ``--flags``, not
    ``key=value`` words. The docstring's first line is the command's line in ``ks-torchrl --help``;
    the rest goes to its own ``--help``.
    """

    name: ClassVar[str]
    rest: ClassVar[str] = ""
    leading: ClassVar[tuple] = ()
    flags: ClassVar[bool] = False

    def run(self, call: Call) -> int:   # pragma: no cover - every command defines it
        raise NotImplementedError


def _kind(hint) -> str:
    hint = next((a for a in typing.get_args(hint) if a is not type(None)), hint)   # Optional[int] -> int
    return {int: "an integer", float: "a number", bool: "true or false"}.get(hint, "a plain value")


def _check_choice(f: dataclasses.Field, value) -> None:
    choices = _choices(f)
    if choices and value is not None and value not in choices:
        raise OptionError(f"{f.name}={value!r} is not valid; valid values: {', '.join(map(str, choices))}")


def parse_words(command: type, words) -> tuple[Command, list]:
    """``(options, other words)`` of ``command``'s ``key=value`` words: a word whose key is a field
    sets it (converted to the field's type; a key given twice, a value of the wrong type or not
    among the valid ones is an :class:`OptionError`); the other words stay, in order, for a
    command that takes them (``rest``). Other words where it takes none, or a required key left
    out, are a usage error (SystemExit naming them)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    fields = {f.name: f for f in dataclasses.fields(command)}
    hints = typing.get_type_hints(command)
    words = list(words)
    lead = []
    for key in command.leading:   # the leading bare words, as key=value
        if words and "=" not in words[0]:
            lead.append(f"{key}={words.pop(0)}")
    cfg, given, rest = OmegaConf.structured(command), {}, []
    for word in lead + words:
        key, sep, value = word.partition("=")
        if not sep or key not in fields:
            rest.append(word)
            continue
        given.setdefault(key, []).append(value)
        if len(given[key]) > 1:
            raise OptionError(f"more than one {key} given: {', '.join(given[key])}")
        try:   # a value is plain text, never an OmegaConf interpolation
            OmegaConf.update(cfg, key, value.replace("${", "\\${"))
            converted = cfg[key]
        except OmegaConfBaseException:
            raise OptionError(f"{key}={value!r} is not {_kind(hints[key])}") from None
        _check_choice(fields[key], converted)
    if not command.rest:
        refuse_rest(command, rest)
    missing = OmegaConf.missing_keys(cfg)
    if missing:
        key = sorted(missing)[0]
        raise SystemExit(f"{command.name} needs {key}=<{fields[key].metadata['metavar'] or key}>")
    return OmegaConf.to_object(cfg), rest


def refuse_rest(command: type, rest: list) -> None:
    """A usage error (SystemExit) for the words of a command that takes only its options."""
    for word in rest:
        if "=" not in word:
            raise SystemExit(f"argument {word!r} is not of the form key=value")
    if rest:
        keys = ", ".join(f"{f.name}=" for f in dataclasses.fields(command))
        raise SystemExit(f"unknown arguments {rest}; {command.name} takes {keys}")


def _width() -> int:
    return max(min(shutil.get_terminal_size().columns - 2, 110), 60)


def _keys_help(command: type) -> str:
    """The ``--help`` list of a command's ``key=value`` options: ``key=default`` (``key=<what>``
    where there is no default) and its help, one key a paragraph."""
    rows = []
    for f in dataclasses.fields(command):
        default, what = f.default, f.metadata["metavar"] or f.name
        left = f"  {f.name}=" + (f"<{what}>" if default is None or default is MISSING else str(default))
        choices = f.metadata["choices"]
        text = f.metadata["help"] + (" (required)" if default is MISSING else "") + \
            (f"; one of {', '.join(map(str, choices))}" if choices and not callable(choices) else "")
        rows.append((left, text))
    pad = min(max([len(left) for left, _ in rows], default=0) + 2, 30)
    lines = ["keys (key=value words; the default after '='):"] if rows else []
    for left, text in rows:
        if len(left) >= pad:   # a long key=<what> on a line of its own
            lines, left = lines + [left], ""
        lines.append(textwrap.fill(text, _width(), initial_indent=left.ljust(pad), subsequent_indent=" " * pad))
    return "\n".join(lines)


def _add_flags(p: argparse.ArgumentParser, command: type) -> None:
    hints = typing.get_type_hints(command)
    for f in dataclasses.fields(command):
        kind, default, choices = hints[f.name], f.default, _choices(f)
        text = f.metadata["help"].replace("%", "%%") + ("; one of %(choices)s" if choices else "")
        if kind is bool:
            p.add_argument("--" + f.name.replace("_", "-"), action="store_true", help=text)
            continue
        names = [f.name] if f.metadata["nargs"] else ["--" + f.name.replace("_", "-")]
        # a metavar always: argparse would list lazy choices (import their module) to make one
        p.add_argument(*names, **({"nargs": f.metadata["nargs"]} if f.metadata["nargs"] else {"type": kind}),
                       default=None if default is MISSING else default, choices=choices or None,
                       help=text + ("" if default is MISSING else " (default: %(default)s)"),
                       metavar=f.metadata["metavar"] or (f.name if f.metadata["nargs"] else f.name.upper()))


def add_command(sub, command: type) -> None:
    """``command``'s subparser: its help and description from the docstring, its options from the
    fields (``--flags`` or the ``key=value`` list in the help), and ``--json``."""
    summary, _, details = (command.__doc__ or "").strip().partition("\n\n")
    summary = " ".join(summary.split())
    description = "\n\n".join(textwrap.fill(" ".join(part.split()), _width()) for part in [summary, details]
                              if part.strip())
    p = sub.add_parser(command.name, help=summary.replace("%", "%%"), description=description,
                       epilog=None if command.flags else _keys_help(command),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    if command.flags:
        _add_flags(p, command)
    else:
        words = "; other words: ".join((["the keys below"] if dataclasses.fields(command) else [])
                                       + ([command.rest] if command.rest else []))
        p.add_argument("words", nargs="*", metavar="key=value", help=words.replace("%", "%%"))
    p.add_argument("--json", action="store_true", help="print the result as one JSON document")
    p.set_defaults(schema=command)


def parse(args: argparse.Namespace) -> tuple[Command, Call]:
    """``(options, call)`` of a command line parsed by the parser of :func:`add_command`."""
    command = args.schema
    if command.flags:
        return command(**{f.name: getattr(args, f.name) for f in dataclasses.fields(command)}), \
            Call(command.name, [], [], args.json)
    options, rest = parse_words(command, args.words)
    return options, Call(command.name, list(args.words), rest, args.json)
