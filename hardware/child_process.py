"""A child process that serves commands over a pipe: the device emulators and the HIL bridge.

The child runs ``target(conn, *args)`` in a fresh (spawned) interpreter, first sends one hello
value (e.g. the pty path it serves), then answers each ``(command, args)`` with a result, or an
exception object which :meth:`ChildServer.call` raises here (the child reads them with
:func:`next_command`). A separate process, not a thread: dynamixel-sdk busy-waits, and a child
keeps the emulated device's timing off the host's GIL.
"""

import contextlib
import multiprocessing
import signal
import sys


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


@contextlib.contextmanager
def _main_module_hidden():
    """While a child is spawned: the parent's ``__main__`` hidden from multiprocessing, so the
    child does not re-import the user's script (the targets live in palpate's own modules).
    Without it, a script that starts an emulator at its top level, with no ``if __name__ ==
    "__main__"`` guard, would start it again in every child (multiprocessing's RuntimeError,
    then an EOFError in the parent)."""
    main = sys.modules.get("__main__")
    saved = {}
    if main is not None:
        for name in ("__file__", "__spec__"):
            if name in vars(main):
                saved[name] = vars(main)[name]
        if "__file__" in saved:
            del main.__file__
        main.__spec__ = None
    try:
        yield
    finally:
        if main is not None:
            for name, value in saved.items():
                setattr(main, name, value)
            if "__spec__" not in saved:
                with contextlib.suppress(AttributeError):
                    del main.__spec__


def _child_main(target, conn, *args):
    """The child's entry: Ctrl-C in a terminal reaches the whole process group, but the parent
    owns the shutdown (it closes its children in order), so the child ignores SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    target(conn, *args)


class ChildServer:
    """Start ``target`` in a child process; :meth:`call` it; :meth:`close` it (also on exit)."""

    def __init__(self, target, args: tuple, *, name: str, daemon: bool = True,
                 start_timeout_s: float = 30.0, close_timeout_s: float = 5.0):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_child_main, args=(target, child, *args),
                                    daemon=daemon, name=name)
        with _main_module_hidden():
            self._process.start()
        child.close()
        self._close_timeout_s = close_timeout_s
        try:
            if not self._conn.poll(start_timeout_s):
                raise RuntimeError(f"the {name} did not start within {start_timeout_s:g} s")
            self.hello = self._conn.recv()
        except BaseException:  # not started, or a stop signal while it started: end it here
            self._process.kill()
            self._process.join(5.0)
            self._conn.close()
            raise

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
