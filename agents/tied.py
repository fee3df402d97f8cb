"""Child processes that never outlive this one, however it ends (SIGKILL included).

:func:`start_tied` runs a command under a POSIX shell (:data:`TIED`) in a process group
of its own, with the reading end of a pipe as the shell's stdin; only this process holds
the writing end.  The shell starts the command in the background and waits for it; a
second background job reads the pipe, and that read ends when this process ends without
having stopped the child first (killed by SIGKILL, ended by ``os._exit``, a worker killed
by its pool): the job then runs the shell command ``on_exit`` (remove a folder, kill
processes) and kills the process group (the command, its children and the shell).

The exit status is the command's (128 + N when a signal N ended it, 127 when it cannot be
run).  Elsewhere than POSIX the command runs as it is, in a process group of its own.
This module imports the standard library only.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Sequence
from typing import Any

__all__ = ["CANNOT_RUN", "TIED", "TiedProcess", "start_tied"]

#: The shell: ``sh -c TIED sh ON_EXIT command...`` (the pipe moves to fd 3, because a
#: background job's stdin is /dev/null).
TIED = """
exec 3<&0
on_exit=$1; shift
"$@" 3<&- &
child=$!
{ read -r _ <&3; eval "$on_exit"; kill -KILL 0; } &
watcher=$!
wait "$child"
status=$?
kill -KILL "$watcher" 2>/dev/null
exit "$status"
"""
#: The shell's exit statuses for a command it cannot find or run.
CANNOT_RUN = (126, 127)
POSIX = os.name == "posix"


class TiedProcess:
    """A child started by :func:`start_tied`.

    Args:
        proc: the shell (or, elsewhere than POSIX, the command).
        write_end: the pipe's writing end, closed once the child has ended.
    """

    def __init__(self, proc: subprocess.Popen[bytes], write_end: int | None) -> None:
        self.proc = proc
        self._write_end = write_end

    def communicate(self, poll_seconds: float) -> bytes:
        """Wait for the child's end; its output.

        The wait wakes every ``poll_seconds``: an interrupt that is not a signal (Ray's task
        cancellation, ``_thread.interrupt_main``) does not end a blocking wait.  Any
        exception while waiting (an interrupt) kills the child first (:meth:`kill`).
        """
        try:
            while True:
                try:
                    output = self.proc.communicate(timeout=poll_seconds)[0]
                    break
                except subprocess.TimeoutExpired:
                    continue
        except BaseException:
            self.kill()
            raise
        self._release()
        return output or b""

    def signal_of_end(self) -> int | None:
        """The signal that ended the command (-N from Popen, 128 + N from the shell), else None."""
        code = self.proc.returncode
        if code is None:
            return None
        if code < 0:
            return -code
        if POSIX and code > 128:
            return code - 128
        return None

    def kill(self) -> None:
        """Kill the child's process group at once (``on_exit`` is not run) and reap it."""
        try:
            if hasattr(os, "killpg"):
                os.killpg(self.proc.pid, signal.SIGKILL)
            else:
                self.proc.kill()
        except (ProcessLookupError, PermissionError):
            pass
        self.proc.wait()
        self._release()

    def _release(self) -> None:
        if self._write_end is not None:
            os.close(self._write_end)  # the shell has ended: nothing reads the pipe any more
            self._write_end = None


def start_tied(command: Sequence[str], on_exit: str = ":", **popen: Any) -> TiedProcess:
    """Start ``command`` tied to this process (the module docstring).

    Args:
        command: the program and its arguments.
        on_exit: a POSIX shell command run if this process ends first (e.g. ``rm -rf DIR``;
            quote its words with :func:`shlex.quote`).
        **popen: more :class:`subprocess.Popen` arguments (``cwd``, ``env``, ``stdout``, ...;
            not ``stdin``, which is the pipe).

    Raises:
        OSError: the shell (elsewhere than POSIX, the command) cannot be started.
    """
    popen.setdefault("start_new_session", True)  # its own process group, killed as one
    if not POSIX:
        return TiedProcess(subprocess.Popen(list(command), stdin=subprocess.DEVNULL, **popen), None)
    read_end, write_end = os.pipe()
    try:
        proc = subprocess.Popen(["/bin/sh", "-c", TIED, "sh", on_exit, *command], stdin=read_end, **popen)
    except BaseException:
        os.close(write_end)
        raise
    finally:
        os.close(read_end)
    return TiedProcess(proc, write_end)
