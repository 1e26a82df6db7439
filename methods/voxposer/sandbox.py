"""Running a language model's code, which is untrusted: a checked subset of Python in a forked,
locked-down child process.

VoxPoser executes the programs its language model returns (the official ``exec_safe`` bans the
substrings ``import`` and ``__`` and replaces ``exec``/``eval``). Here a program passes three
fences before and while it runs:

1. **The text** (:func:`check_program`): it must parse; no ``import``, ``__``, ``global``,
   ``nonlocal``, class definitions, decorators, names or attributes starting with ``_``, and none
   of the attributes that reach files, raw memory or interpreter frames (``DENIED_ATTRIBUTES``).
2. **The namespace**: the built-ins are an allowlist (``SAFE_BUILTINS``: no ``open``, ``getattr``,
   ``eval``, ``exec``, ``compile``, ``globals``, ``type``, ...), ``np`` is a proxy holding only
   numerical functions (``NUMPY_NAMES``; no ``load``/``save``/``fromfile``/``ctypeslib``), and the
   rest is the LMP API the caller hands in.
3. **The process** (:func:`run_in_child`): the program runs in a child forked for it, whose
   standard streams point at ``/dev/null`` and whose only other open file is the socket back to
   the parent; ``RLIMIT_NOFILE`` then forbids opening any file or socket, ``RLIMIT_FSIZE`` writing
   one, ``RLIMIT_AS`` bounds its memory (the parent's address space plus ``memory_mb``) and the
   parent kills it after ``time_s`` of its own running (time the parent spends answering its
   requests, e.g. a language-model call, is not counted). Messages between the two are JSON lines
   the parent parses with size caps; the parent never unpickles anything from the child.

Any refusal, exception, memory error or timeout is an :class:`SandboxError` whose message says
which (the VoxPoser runner ends the episode as ``lmp_error`` with it).
"""
from __future__ import annotations

import ast
import base64
import json
import os
import resource
import select
import signal
import socket
import time
from typing import Any, Callable

import numpy as np

__all__ = ["SandboxError", "check_program", "run_program", "run_in_child", "safe_namespace", "encode_array",
           "decode_array", "DENIED_ATTRIBUTES", "SAFE_BUILTINS", "NUMPY_NAMES"]

#: the largest JSON line either side accepts (bytes)
MAX_MESSAGE = 64 << 20
#: array dtypes a result may carry
ARRAY_DTYPES = ("float32", "float64", "int32", "int64", "bool", "uint8")


class SandboxError(RuntimeError):
    """A program was refused, raised, ran out of time or memory (the message says which)."""


# --------------------------------------------------------------------------- fence 1: the text
#: attributes a program may not touch, whatever the object (files, raw memory, frames, code)
DENIED_ATTRIBUTES = frozenset({
    "tofile", "dump", "dumps", "ctypes", "data", "base", "load", "loads", "save", "savez", "savetxt", "loadtxt",
    "fromfile", "frombuffer", "memmap", "lib", "f2py", "testing", "distutils", "os", "sys", "format", "format_map",
    "gi_frame", "gi_code", "gi_yieldfrom", "cr_frame", "cr_code", "ag_frame", "ag_code", "f_globals", "f_locals",
    "f_builtins", "f_back", "f_code", "tb_frame", "tb_next", "co_code", "co_consts", "mro", "register",
    "setflags", "resize", "byteswap", "getfield", "setfield", "put", "itemset",
})
#: substrings refused anywhere in the text (the official exec_safe's list)
BANNED_PHRASES = ("import", "__")


def check_program(code: str) -> ast.Module:
    """The parsed program, or SandboxError naming the first thing refused."""
    if not isinstance(code, str) or not code.strip():
        raise SandboxError("refused: the program is empty")
    for phrase in BANNED_PHRASES:
        if phrase in code:
            raise SandboxError(f"refused: the program contains {phrase!r}")
    try:
        tree = ast.parse(code, mode="exec")
    except SyntaxError as e:
        raise SandboxError(f"refused: not Python (SyntaxError: {e.msg}, line {e.lineno})") from None
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            raise SandboxError(f"refused: import (line {node.lineno})")
        if isinstance(node, (ast.Global, ast.Nonlocal)):
            raise SandboxError(f"refused: {type(node).__name__.lower()} (line {node.lineno})")
        if isinstance(node, ast.ClassDef):
            raise SandboxError(f"refused: class definition (line {node.lineno})")
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and getattr(node, "decorator_list", None):
            raise SandboxError(f"refused: decorator (line {node.lineno})")
        if isinstance(node, (ast.AsyncFunctionDef, ast.Await, ast.AsyncFor, ast.AsyncWith)):
            raise SandboxError(f"refused: async code (line {node.lineno})")
        name = None
        if isinstance(node, ast.Name):
            name = node.id
        elif isinstance(node, ast.Attribute):
            name = node.attr
            if name in DENIED_ATTRIBUTES:
                raise SandboxError(f"refused: attribute .{name} (line {node.lineno})")
        elif isinstance(node, (ast.FunctionDef, ast.arg, ast.keyword)):
            name = getattr(node, "name", None) or getattr(node, "arg", None)
        if name and name.startswith("_"):
            raise SandboxError(f"refused: name {name!r} starts with '_' (line {getattr(node, 'lineno', '?')})")
    return tree


# --------------------------------------------------------------------------- fence 2: the namespace
SAFE_BUILTINS = ("abs", "all", "any", "bool", "dict", "divmod", "enumerate", "float", "int", "isinstance", "len",
                 "list", "max", "min", "pow", "range", "reversed", "round", "set", "slice", "sorted", "str", "sum",
                 "tuple", "zip", "True", "False", "None", "ArithmeticError", "AssertionError", "Exception",
                 "IndexError", "KeyError", "TypeError", "ValueError", "ZeroDivisionError")
#: what ``np`` holds inside a program
NUMPY_NAMES = ("abs", "all", "allclose", "any", "arange", "arccos", "arcsin", "arctan", "arctan2", "argmax", "argmin",
               "argwhere", "around", "array", "asarray", "ceil", "clip", "concatenate", "cos", "cross", "cumsum",
               "deg2rad", "degrees", "diff", "dot", "exp", "expand_dims", "eye", "float32", "float64", "floor", "full",
               "full_like", "hstack", "hypot", "indices", "inf", "int32", "int64", "interp", "isclose", "linspace",
               "logical_and", "logical_not", "logical_or", "max", "maximum", "mean", "median", "meshgrid", "min",
               "minimum", "nan", "newaxis", "nonzero", "ones", "ones_like", "outer", "percentile", "pi", "prod",
               "rad2deg", "radians", "repeat", "reshape", "round", "sign", "sin", "sqrt", "square", "squeeze",
               "stack", "std", "sum", "tan", "tile", "transpose", "unique", "vstack", "where", "zeros", "zeros_like")


class _Namespace:
    """A read-only bag of names (``np`` and ``np.linalg`` inside a program)."""

    def __init__(self, label: str, values: dict):
        object.__setattr__(self, "_label", label)
        object.__setattr__(self, "_values", dict(values))

    def __getattr__(self, name):
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(f"{self._label} has no {name!r} in the sandbox") from None

    def __setattr__(self, name, value):
        raise AttributeError(f"{self._label} is read-only in the sandbox")

    def __repr__(self):
        return f"<sandbox {self._label}>"


def _numpy_proxy() -> _Namespace:
    values = {n: getattr(np, n) for n in NUMPY_NAMES}
    values["linalg"] = _Namespace("np.linalg", {"norm": np.linalg.norm})
    return _Namespace("np", values)


def _loaded_only_import(name, globals=None, locals=None, fromlist=(), level=0):
    """The built-ins' ``__import__`` inside a program: numpy's C code imports its helpers through
    the running frame's built-ins (``ndarray.sum`` -> ``numpy._core._methods``), so one must be
    there; it returns modules already loaded and loads none. A program cannot name it (no ``_``
    names, no ``import``)."""
    import builtins
    import sys
    if level != 0 or name not in sys.modules:
        raise ImportError(f"no module {name!r} in the sandbox")
    return builtins.__import__(name, globals, locals, fromlist, level)


def safe_namespace(api: dict[str, Any], printed: list | None = None) -> dict:
    """Globals for a program: the allowed built-ins, ``np``, and ``api`` (the LMP functions)."""
    import builtins
    b = {n: getattr(builtins, n) for n in SAFE_BUILTINS}
    b["__import__"] = _loaded_only_import
    out = printed if printed is not None else []
    b["print"] = lambda *a, **k: out.append(" ".join(str(x) for x in a)[:2000])
    g = {"__builtins__": b, "np": _numpy_proxy()}
    for k, v in api.items():
        if k.startswith("_"):
            raise ValueError(f"api name {k!r} starts with '_'")
        g[k] = v
    return g


def run_program(code: str, api: dict[str, Any], local_vars: dict | None = None) -> dict:
    """Checks and runs ``code`` in the restricted namespace *in this process* (the process fence is
    :func:`run_in_child`'s); returns its local variables. Exceptions become SandboxError."""
    tree = check_program(code)
    g = safe_namespace(api)
    lv = dict(local_vars or {})
    try:
        exec(compile(tree, "<lmp>", "exec"), g, lv)
    except SandboxError:
        raise
    except MemoryError:
        raise SandboxError("out of memory") from None
    except RecursionError:
        raise SandboxError("raised RecursionError") from None
    except Exception as e:  # noqa: BLE001 - the program's own error, reported
        raise SandboxError(f"raised {type(e).__name__}: {str(e)[:300]}") from None
    return lv


# --------------------------------------------------------------------------- fence 3: the process
def encode_array(a) -> dict:
    a = np.ascontiguousarray(a)
    if str(a.dtype) not in ARRAY_DTYPES:
        a = a.astype(np.float64)
    return {"dtype": str(a.dtype), "shape": list(a.shape), "b64": base64.b64encode(a.tobytes()).decode()}


def decode_array(d, max_elements: int = 1 << 24) -> np.ndarray:
    """An array the child sent; anything malformed is a SandboxError (never eval/pickle)."""
    if not isinstance(d, dict) or d.get("dtype") not in ARRAY_DTYPES or not isinstance(d.get("shape"), list):
        raise SandboxError("malformed array in the child's result")
    shape = tuple(int(s) for s in d["shape"])
    n = int(np.prod(shape)) if shape else 1
    if any(s < 0 for s in shape) or n > max_elements:
        raise SandboxError("array in the child's result too large")
    raw = base64.b64decode(str(d.get("b64", "")), validate=True)
    dt = np.dtype(d["dtype"])
    if len(raw) != n * dt.itemsize:
        raise SandboxError("array in the child's result has the wrong size")
    return np.frombuffer(raw, dt).reshape(shape).copy()


def _send(sock: socket.socket, msg: dict) -> None:
    sock.sendall(json.dumps(msg).encode() + b"\n")


class _Lines:
    """Newline-delimited JSON from a socket, each line at most MAX_MESSAGE bytes."""

    def __init__(self, sock):
        self.sock, self.buf = sock, b""

    def ready(self) -> dict | None:
        i = self.buf.find(b"\n")
        if i < 0:
            if len(self.buf) > MAX_MESSAGE:
                raise SandboxError("the child's message is too large")
            return None
        line, self.buf = self.buf[:i], self.buf[i + 1:]
        try:
            msg = json.loads(line)
        except ValueError:
            raise SandboxError("the child sent a malformed message") from None
        if not isinstance(msg, dict):
            raise SandboxError("the child sent a malformed message")
        return msg

    def feed(self) -> bool:
        chunk = self.sock.recv(1 << 20)
        if not chunk:
            return False
        self.buf += chunk
        return True


def _lock_down(fd: int, vm_bytes: int, memory_mb: float, time_s: float) -> None:
    """In the child: stdio to /dev/null, the socket as fd 3, every other fd closed, then no new
    files, no file writes, bounded memory and CPU."""
    null = os.open(os.devnull, os.O_RDWR)
    for std in (0, 1, 2):
        os.dup2(null, std)
    os.dup2(fd, 3)
    os.closerange(4, 1 << 16)          # the /dev/null descriptor too (0-2 are copies of it)
    resource.setrlimit(resource.RLIMIT_NOFILE, (4, 4))
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
    limit = int(vm_bytes + memory_mb * (1 << 20))
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    cpu = int(max(1, time_s * 2 + 1))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
    signal.signal(signal.SIGXFSZ, signal.SIG_DFL)


_PAGE = os.sysconf("SC_PAGE_SIZE")


def run_in_child(work: Callable[[Callable[[dict], dict]], Any], *, time_s: float, memory_mb: float,
                 on_request: Callable[[dict], dict]) -> Any:
    """Runs ``work(request)`` in a forked, locked-down child and returns what it returned (JSON
    data). ``request(msg) -> reply`` inside the child sends ``msg`` to the parent, where
    ``on_request(msg)`` answers it (its time is not the child's). Raises SandboxError for a
    refusal, an exception, a memory error, a timeout or a child that died."""
    parent_sock, child_sock = socket.socketpair()
    with open("/proc/self/statm", "rb") as f:
        vm_bytes = int(f.read().split()[0]) * _PAGE     # read before the child's descriptors are locked
    pid = os.fork()
    if pid == 0:   # ------------------------------------------------------------ the child
        code = 1
        try:
            parent_sock.close()
            _lock_down(child_sock.fileno(), vm_bytes, memory_mb, time_s)
            sock = socket.socket(fileno=3)
            lines = _Lines(sock)

            def request(msg: dict) -> dict:
                _send(sock, {"op": "request", "msg": msg})
                while True:
                    reply = lines.ready()
                    if reply is not None:
                        if "error" in reply:
                            raise SandboxError(str(reply["error"]))
                        return reply.get("reply", {})
                    if not lines.feed():
                        os._exit(1)

            try:
                result = work(request)
                _send(sock, {"op": "done", "result": result})
                code = 0
            except SandboxError as e:
                _send(sock, {"op": "error", "message": str(e)})
            except MemoryError:
                _send(sock, {"op": "error", "message": "out of memory"})
            except Exception as e:  # noqa: BLE001
                _send(sock, {"op": "error", "message": f"raised {type(e).__name__}: {str(e)[:300]}"})
        except BaseException:  # noqa: BLE001
            pass
        finally:
            os._exit(code)
    # ---------------------------------------------------------------------------- the parent
    child_sock.close()
    lines = _Lines(parent_sock)
    used, t = 0.0, time.monotonic()
    try:
        while True:
            msg = lines.ready()
            if msg is None:
                left = time_s - used - (time.monotonic() - t)
                if left <= 0:
                    raise SandboxError(f"timed out: ran past {time_s:g} s")
                r, _, _ = select.select([parent_sock], [], [], left)
                if r and not lines.feed():
                    _, status = os.waitpid(pid, 0)
                    pid = 0
                    why = (f"killed by signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status)
                           else f"exit {os.WEXITSTATUS(status)}")
                    raise SandboxError(f"the program's process ended without a result ({why})")
                continue
            op = msg.get("op")
            if op == "done":
                return msg.get("result")
            if op == "error":
                raise SandboxError(str(msg.get("message", "error"))[:500])
            if op == "request":
                used += time.monotonic() - t
                try:
                    reply = {"reply": on_request(msg.get("msg") or {})}
                except SandboxError as e:
                    reply = {"error": str(e)}
                _send(parent_sock, reply)
                t = time.monotonic()
                continue
            raise SandboxError("the child sent a malformed message")
    finally:
        parent_sock.close()
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass
