"""The commands of the `limrsf` command line, one module per stage; `limrsf.cli` builds the parser from them.

Each module has `add_to(sub)`, which declares its commands and options on the top-level subparsers, and one
handler per command, `run_*(args, cfg) -> int`: a lazy import of its stage, one call, and the result's own
summary printed. Library code never prints; handlers never format results.

An option whose default is a configuration value is declared with `config_option`: it defaults to None and,
when given, overrides its configuration key (`limrsf.cli` applies it after --config and --set), so the
configuration a stage reads, and writes into its provenance, is the one the command line asked for.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from limrsf.config import Config
from limrsf.errors import InputError, require_dir, require_file

Handler = Callable[[argparse.Namespace, Config], int]
CONFIG_KEYS = "_config_keys"  # parser default: option dest -> (its flag, the configuration key(s) it sets)


def command(sub: argparse._SubParsersAction, name: str, help_: str, handler: Handler | None = None,
            ) -> argparse.ArgumentParser:
    """Add the command `name` with its handler; its --help shows `help_`."""
    sp = sub.add_parser(name, help=help_, description=help_)
    if handler is not None:
        sp.set_defaults(handler=handler)
    return sp


def group(sub: argparse._SubParsersAction, name: str, help_: str, metavar: str) -> argparse._SubParsersAction:
    """Add the command `name` whose subcommands (`limrsf NAME SUB`) are added to the returned subparsers."""
    inner = command(sub, name, help_).add_subparsers(dest=f"{name}_command", metavar=metavar)
    inner.required = True
    return inner


def config_option(parser: argparse.ArgumentParser, flag: str, key: str | tuple[str, ...], help_: str,
                  **kwargs: Any) -> None:
    """An option that sets the configuration key `key` (a tuple: one per element of a tuple value)."""
    keys = (key,) if isinstance(key, str) else key
    shown = " and ".join(keys)
    action = parser.add_argument(flag, default=None, help=f"{help_} (default: {shown} of the configuration)", **kwargs)
    parser.set_defaults(**{CONFIG_KEYS: {**(parser.get_default(CONFIG_KEYS) or {}), action.dest: (flag, keys)}})


def option_overrides(args: argparse.Namespace) -> list[tuple[str, dict[str, dict[str, Any]]]]:
    """(flag, {section: {key: value}}) of each configuration option given on the command line."""
    out = []
    for dest, (flag, keys) in (getattr(args, CONFIG_KEYS, None) or {}).items():
        value = getattr(args, dest)
        if value is None:
            continue
        values: dict[str, dict[str, Any]] = {}
        for key, v in zip(keys, value if len(keys) > 1 else (value,)):
            section, _, name = key.partition(".")
            values.setdefault(section, {})[name] = v
        out.append((flag, values))
    return out


def existing(kind: str) -> Callable[[str], str]:
    """Argument check run before any work: a missing input is a one-line error, exit 2."""

    def check(value: str) -> str:
        if kind == "dir":
            require_dir(value)
        elif kind == "path":
            if not Path(value).exists():
                raise InputError("no such file or folder", value)
        else:
            require_file(value)
        return value

    return check


def output(kind: str = "file") -> Callable[[str], str]:
    """Argument check run before any work: an output file that names a folder (or an output folder that names a
    file), or one below a file, is a one-line error, exit 2. Nothing is created."""
    from limrsf.fileio import check_output

    def check(value: str) -> str:
        check_output(value, folder=kind == "folder")
        return value

    return check


def lidar_mode(value: str) -> tuple[int, int]:
    """`COLUMNSxRATE` (e.g. 1024x10) as (columns, rate_hz)."""
    cols, x, rate = value.partition("x")
    if not (x and cols.isdigit() and rate.isdigit()):
        raise argparse.ArgumentTypeError(f"expected COLUMNSxRATE such as 1024x10, got {value!r}")
    return int(cols), int(rate)


def print_lines(lines: Iterable[str]) -> int:
    """Print a result's summary on stdout; 0, the handler's exit code."""
    for line in lines:
        print(line)
    return 0


def write_json(path: str | Path | None, data: Any) -> None:
    """Write a command's `--json` report atomically (no-op without a path)."""
    from limrsf.fileio import write_text

    if path:
        write_text(path, json.dumps(data, indent=2, sort_keys=False, default=float) + "\n")
