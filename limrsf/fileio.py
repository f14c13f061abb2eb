"""Atomic file output and the small text formats (YAML) every stage shares.

Outputs are written to a temporary file in the target folder, then renamed, so a crash or Ctrl-C never
leaves a half-written file under the final name.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from limrsf.errors import LimrsfError


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it to `path`, on error remove it."""
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_yaml(path: str | Path, data: Any, header: str = "") -> None:
    """Write `data` as block-style YAML atomically; `header` lines become leading comments."""
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    prefix = "".join(f"# {line}\n" for line in header.splitlines()) if header else ""
    write_text(path, prefix + body)


def read_yaml(path: str | Path) -> Any:
    """Read a YAML file; a missing file or a syntax error becomes a LimrsfError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise LimrsfError("no such file", p)
    try:
        return yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise LimrsfError(f"not valid YAML{where}", p) from None
    except UnicodeDecodeError:
        raise LimrsfError("not a text file", p) from None
