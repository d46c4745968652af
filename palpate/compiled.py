"""Compiled kernels without a compiler at start-up: numba's ahead-of-time (pycc) extension
modules, built once per machine into a user cache and loaded later without importing numba.

A kernel is a plain Python function over scalars and numpy arrays (the readable reference,
testable uncompiled) plus a numba signature. :func:`load` returns an extension module exporting
the kernels of one owner, or None when none can be had (the caller then runs numba's JIT or the
plain Python). Importing numba costs about 0.4 s of CPU and JIT-compiling a kernel 1-2 s per
process (numba's own ``cache=True`` still imports numba); loading the built module costs
milliseconds, which is what a short command such as ``palpate fuse`` needs.

- Cache: ``$PALPATE_CACHE_DIR``, else ``$XDG_CACHE_HOME/palpate``, else ``~/.cache/palpate``
  (a user folder, so a read-only install works); the file name carries a hash of the kernels'
  code (bytecode, constants and the global constants they read), their signatures, the Python
  and numpy versions and the machine, so a changed kernel or environment is never loaded stale.
- Build: in a child process (``python -m palpate.compiled MODULE FUNCTION:SIGNATURE ...``), so
  numba's and the C compiler's output never reaches this process's stdout; written beside the
  cache file and renamed into place (two processes building at once both end with a whole file).
  It needs numba and a C compiler; without them (or with ``PALPATE_NO_AOT=1``) load returns None.

Only the standard library and numpy (whose C API the modules use) are imported here.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import importlib.util
import marshal
import os
import platform
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy  # the compiled modules use numpy's C API: its version is part of the key

#: Set to 1 to never load or build compiled modules (the JIT or plain Python runs instead).
DISABLE_ENV = "PALPATE_NO_AOT"
CACHE_ENV = "PALPATE_CACHE_DIR"
_loaded: dict[str, object] = {}


def cache_dir() -> Path | None:
    """The user cache folder for compiled modules, or None when no home or cache is set."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]) / "palpate"
    home = os.path.expanduser("~")
    return None if home == "~" else Path(home) / ".cache" / "palpate"


def _key(owner: str, kernels: dict) -> str:
    h = hashlib.sha256()
    h.update(f"{owner}|{sys.version}|{platform.machine()}|{numpy.__version__}".encode())
    for name, (fn, signature) in sorted(kernels.items()):
        code = fn.__code__
        h.update(name.encode() + signature.encode())
        h.update(marshal.dumps(code.co_code) + marshal.dumps(code.co_consts)
                 + marshal.dumps(code.co_names) + marshal.dumps(code.co_varnames))
        for global_name in code.co_names:  # constants the kernel reads (tables, limits)
            value = fn.__globals__.get(global_name)
            if isinstance(value, (int, float, str, tuple)):
                h.update(f"{global_name}={value!r}".encode())
    return h.hexdigest()[:16]


def load(owner: str, kernels: dict, *, announce: str = "") -> object | None:
    """The compiled module of ``kernels`` (export name -> (function, numba signature)), all
    defined at the top level of the module ``owner``; built on first use (``announce``, when
    given, is printed to stderr before a build: it takes 5-15 s). None when disabled or
    impossible."""
    if os.environ.get(DISABLE_ENV, "") not in ("", "0"):
        return None
    folder = cache_dir()
    if folder is None:
        return None
    key = _key(owner, kernels)
    name = f"_palpate_{owner.rsplit('.', 1)[-1]}_{key}"
    if name in _loaded:
        return _loaded[name]
    path = folder / (name + importlib.machinery.EXTENSION_SUFFIXES[0])
    if not path.exists():
        if announce:
            print(announce + f" (once per machine; cached in {folder})", file=sys.stderr)
        if not _build(owner, kernels, name, folder, path):
            _loaded[name] = None
            return None
    try:
        loader = importlib.machinery.ExtensionFileLoader(name, str(path))
        spec = importlib.util.spec_from_loader(name, loader)
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except (ImportError, OSError):
        module = None
    _loaded[name] = module
    return module


def _build(owner: str, kernels: dict, name: str, folder: Path, path: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=folder))
    except OSError:
        return False
    try:
        specs = [f"{export}={fn.__name__}:{signature}"
                 for export, (fn, signature) in sorted(kernels.items())]
        done = subprocess.run([sys.executable, "-m", "palpate.compiled", owner, name, str(tmp),
                               *specs], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              stdin=subprocess.DEVNULL, timeout=600, check=False)
        built = tmp / path.name
        if done.returncode != 0 or not built.exists():
            return False
        os.replace(built, path)
        return True
    except (OSError, subprocess.SubprocessError):
        return False
    finally:
        for leftover in tmp.glob("**/*"):
            if leftover.is_file():
                leftover.unlink(missing_ok=True)
        for leftover in sorted(tmp.glob("**/*"), reverse=True):
            if leftover.is_dir():
                leftover.rmdir()
        tmp.rmdir()


def _main(argv: list[str]) -> int:
    """Child process: compile ``owner``'s functions into the extension module ``name``."""
    owner, name, out_dir, *specs = argv
    warnings.simplefilter("ignore")
    # The build child only: a process that loads an already built kernel never imports
    # numba's ahead-of-time compiler.
    from numba.pycc import CC

    module = importlib.import_module(owner)
    cc = CC(name)
    cc.output_dir = out_dir
    cc.verbose = False
    for spec in specs:
        export, rest = spec.split("=", 1)
        function, signature = rest.split(":", 1)
        cc.export(export, signature)(getattr(module, function))
    cc.compile()
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
