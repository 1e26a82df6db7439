"""Bad input: one line naming what is wrong, exit code 2."""
from __future__ import annotations

import argparse
import sys
from typing import NoReturn


class InputError(Exception):
    """Raised for bad user input; the CLI prints ``error: <message>`` and exits 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise InputError(f"{self.prog}: {message}")


def method_class(name: str, flag: str = "--method"):
    """The Runner class for a method name (or ``package.module:ClassName``), else an InputError."""
    from methods.runner import get_runner
    try:
        return get_runner(name)
    except KeyError as e:
        raise InputError(f"{flag}: {e.args[0]}") from None


def fail(message: str) -> int:
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2
