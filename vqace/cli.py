"""Shared plumbing for command-line tools: one error line, exit code 2, no traceback for expected errors."""

from __future__ import annotations

import functools
import logging
import sys
from pathlib import Path

from vqace.errors import InputError, VQACEError

EXIT_USER_ERROR = 2


def main_wrapper(prog: str):
    """Decorate a ``main(argv) -> int`` so a :class:`VQACEError` prints ``prog: error: <message>`` and exits 2."""

    def deco(fn):
        @functools.wraps(fn)
        def wrapped(argv=None):
            logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
            try:
                return fn(argv)
            except VQACEError as exc:
                print(f"{prog}: error: {exc}", file=sys.stderr)
                return EXIT_USER_ERROR
            except KeyboardInterrupt:
                print(f"{prog}: interrupted", file=sys.stderr)
                return 130

        return wrapped

    return deco


def read_yaml_mapping(path: str | Path, what: str) -> dict:
    """A recipe's YAML config file as a dict (empty file: ``{}``).

    Args:
        path: the file.
        what: what its top level maps, for the error (e.g. ``"TrainConfig fields"``).

    Raises:
        InputError: one line naming the file: missing / unreadable, not valid YAML, or not a mapping.
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping of {what}")
    return data


def parse_overrides(items) -> dict:
    """``--set FIELD=VALUE`` items as ``{field: value}``, each value parsed as YAML (``3`` -> int, ``[1, 2]`` -> list).

    Raises:
        InputError: an item without ``=`` or a field name, or a value that is not valid YAML.
    """
    import yaml

    fields = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise InputError(f"--set: expected FIELD=VALUE, got {item!r}")
        try:
            fields[name.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise InputError(f"--set {name.strip()}: not a valid YAML value: {' '.join(str(exc).split())}") from None
    return fields
