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


def fail(message: str) -> int:
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2
