"""A CasADi function compiled by the system C compiler, in a way an interrupt stops at once.

CasADi's own JIT (the ``"shell"`` compiler) runs the compiler through C's ``system()``,
which ignores SIGINT in the calling process while the compiler runs: Ctrl-C sent to the
process alone was lost, and Ctrl-C sent to its process group killed the compiler, which
CasADi reported as a failed compilation, indistinguishable from a missing compiler.
:func:`compile_function` does the same work itself: CasADi generates the C code, the
compiler runs as a child process that Python waits for (so a signal's handler runs at
once), and ``casadi.external`` loads the shared library.

- An exception while the compiler runs (``KeyboardInterrupt``, a worker's ``SystemExit``)
  kills the compiler's whole process group (the driver and its ``cc1``, ``as``, ``ld``),
  removes the build folder and propagates: an interrupt is never a fallback.
- A compiler killed by SIGINT or SIGTERM from outside raises ``KeyboardInterrupt``.
- A compiler that cannot be started (none installed), fails or makes no loadable library
  raises :class:`NoCompiler`, the only case in which the caller may fall back to CasADi's
  virtual machine.

The compiler is ``$CC`` (split like a shell command) when set, else ``gcc`` (CasADi's
default).  It runs in its own process group with its temporary files in the build folder
(``TMPDIR``) and its output captured, so it neither receives the terminal's Ctrl-C nor
holds the caller's stdout and stderr open; and it never outlives the caller
(:func:`agents.tied.start_tied`): when the caller ends without stopping it (killed by
SIGKILL, say, or a worker ended by its pool), the compiler is killed and the folder removed.

:func:`compile_cached` keeps what a process compiled (the MPC's model functions): a later
agent with the same model reuses it instead of compiling again.
"""

from __future__ import annotations

import os
import shlex
import shutil
import signal
import subprocess
import tempfile
import warnings
from collections.abc import Sequence

import casadi as ca

from agents.tied import CANNOT_RUN, POSIX, start_tied

__all__ = [
    "BUILD_PREFIX",
    "COMPILED_CACHE_SIZE",
    "NoCompiler",
    "compile_cached",
    "compile_function",
    "compiler_command",
]

#: The build folder's prefix (in the temporary folder; removed once the library is loaded).
BUILD_PREFIX = "omr_mpc_jit_"
#: The compiler's last characters of output kept in the :class:`NoCompiler` message.
OUTPUT_TAIL = 400
#: Seconds between two looks while the compiler runs.
POLL_SECONDS = 0.1
#: Compiler deaths that are an interrupt, not a failed compilation.
_INTERRUPTS = (signal.SIGINT, signal.SIGTERM)
#: Compiled functions of this process, by (serialised function, compiler flags): at most this many.
COMPILED_CACHE_SIZE = 16
_COMPILED: dict[tuple[str, tuple[str, ...]], ca.Function] = {}


class NoCompiler(RuntimeError):
    """The C compiler is missing or failed; the message (one line) says which and why."""


def compiler_command() -> list[str]:
    """The compiler's command: ``$CC`` split like a shell command, else ``["gcc"]``."""
    return shlex.split(os.environ.get("CC", "")) or ["gcc"]


def compile_function(fn: ca.Function, flags: Sequence[str] = ()) -> ca.Function:
    """``fn`` compiled to a shared library and loaded (same name, inputs and outputs).

    Args:
        fn: the function (its generated C code is compiled).
        flags: compiler flags (e.g. ``("-O1",)``).

    Returns:
        The compiled function (``casadi.external``).

    Raises:
        NoCompiler: the compiler cannot be started or fails.
        KeyboardInterrupt: the compiler was interrupted; also any exception raised while it
            runs, after the compiler has been killed.
    """
    directory = tempfile.mkdtemp(prefix=BUILD_PREFIX)
    try:
        source, library = os.path.join(directory, "omr_mpc.c"), os.path.join(directory, "omr_mpc.so")
        generator = ca.CodeGenerator("omr_mpc.c")
        generator.add(fn)
        generator.generate(directory + os.sep)
        _run([*compiler_command(), *flags, "-fPIC", "-shared", source, "-o", library], directory)
        try:
            return ca.external(fn.name(), library)  # loaded: the files are not needed any more
        except RuntimeError as exc:  # a "compiler" that made no loadable library
            text = " ".join(str(exc).split())[:OUTPUT_TAIL]
            raise NoCompiler(f"the compiled library cannot be loaded: {text}") from None
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def _run(command: list[str], directory: str) -> None:
    """Run the compiler in ``directory`` and wait for it (see the module docstring)."""
    try:
        compiler = start_tied(
            command,
            on_exit=f"rm -rf {shlex.quote(directory)}",
            cwd=directory,
            env={**os.environ, "TMPDIR": directory},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
    except OSError as exc:  # no such compiler (or shell), or not executable
        raise NoCompiler(f"cannot run the C compiler {command[0]!r}: {exc.strerror or exc}") from None
    output = compiler.communicate(POLL_SECONDS)  # an interrupt kills the compiler and propagates
    text = " ".join(output.decode(errors="replace").split())[-OUTPUT_TAIL:] or "(no output)"
    stopped_by = compiler.signal_of_end()
    if stopped_by in _INTERRUPTS:
        raise KeyboardInterrupt(f"the C compiler was stopped by {signal.Signals(stopped_by).name}")
    if compiler.proc.returncode in CANNOT_RUN and POSIX:
        raise NoCompiler(f"cannot run the C compiler {command[0]!r}: {text}")
    if compiler.proc.returncode != 0:
        raise NoCompiler(f"{shlex.join(command[:1])} exited with status {compiler.proc.returncode}: {text}")


def compile_cached(fn: ca.Function, flags: Sequence[str] = ()) -> tuple[ca.Function, bool]:
    """``fn`` compiled (:func:`compile_function`) once per process, or ``fn`` itself without a compiler.

    The compiled function is kept under ``fn``'s serialisation (its whole expression graph:
    for the MPC's model, horizon, weights, the path's parameters and the prediction model
    all enter the key) and the flags, and the next call with the same function reuses it
    (an evaluation grid builds one agent per episode).  Callers bind their own buffers, so
    agents sharing a compiled function do not share state.  The least recently used entry
    goes when :data:`COMPILED_CACHE_SIZE` are kept.

    Only a missing or failing compiler (:class:`NoCompiler`) falls back to CasADi's virtual
    machine (slower but equivalent), with a warning; an interrupted compilation raises.

    Args:
        fn: the function.
        flags: compiler flags (e.g. ``("-O1",)``).

    Returns:
        (the compiled function, True), or (``fn``, False) when it could not be compiled.
    """
    key = (fn.serialize(), tuple(flags))
    cached = _COMPILED.pop(key, None)
    if cached is not None:
        _COMPILED[key] = cached  # now the most recently used
        return cached, True
    try:
        compiled = compile_function(fn, flags)
    except NoCompiler as exc:
        warnings.warn(f"MPC model compilation failed, using CasADi's virtual machine: {exc}", stacklevel=3)
        return fn, False
    while len(_COMPILED) >= COMPILED_CACHE_SIZE:
        del _COMPILED[next(iter(_COMPILED))]
    _COMPILED[key] = compiled
    return compiled, True
