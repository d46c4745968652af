"""A child process that serves commands over a pipe: the device emulators and the HIL bridge.

The child runs ``target(conn, *args)`` in a fresh (spawned) interpreter, first sends one hello
value (e.g. the pty path it serves), then answers each ``(command, args)`` with a result, or an
exception object which :meth:`ChildServer.call` raises here (the child reads them with
:func:`next_command`). A separate process, not a thread: dynamixel-sdk busy-waits, and a child
keeps the emulated device's timing off the host's GIL.
"""

import multiprocessing


def next_command(conn):
    """The child's side: the next ``(command, args)`` from the parent, or None when the child
    is to end: the parent has gone (EOF) or asked to "close" (acknowledged here)."""
    try:
        command, args = conn.recv()
    except EOFError:
        return None
    if command == "close":
        conn.send(None)
        return None
    return command, args


class ChildServer:
    """Start ``target`` in a child process; :meth:`call` it; :meth:`close` it (also on exit)."""

    def __init__(self, target, args: tuple, *, name: str, daemon: bool = True,
                 start_timeout_s: float = 30.0, close_timeout_s: float = 5.0):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=target, args=(child, *args), daemon=daemon, name=name)
        self._process.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self._process.kill()
            raise RuntimeError(f"the {name} did not start within {start_timeout_s:g} s")
        self._close_timeout_s = close_timeout_s
        self.hello = self._conn.recv()

    def _call(self, command: str, *args):
        self._conn.send((command, args))
        result = self._conn.recv()
        if isinstance(result, Exception):
            raise result
        return result

    def close(self) -> None:
        """Ask the child to stop; kill it if it does not within the close timeout."""
        if self._process.is_alive():
            try:
                self._call("close")
            except (EOFError, BrokenPipeError, OSError):
                pass
            self._process.join(self._close_timeout_s)
            if self._process.is_alive():
                self._process.kill()
                self._process.join(1.0)
        self._conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
