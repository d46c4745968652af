"""Shared fixtures. Tests never read ../shared: everything they need is in the repository."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(autouse=True)
def no_port_left_held():
    """Every command releases the device ports it took (issue 24's one-process-per-port locks):
    a hold left behind in this process would make the next command here take the port as its
    own, unguarded. A test that leaves one fails, naming the ports."""
    from palpate import ports

    yield
    leaked = sorted(ports._HELD_PORTS)
    if leaked:
        for key in leaked:                  # the next test starts clean
            fd, _ = ports._HELD_PORTS.pop(key)
            try:
                import os

                os.close(fd)
            except OSError:
                pass
        pytest.fail(f"the test left device ports held by this process: {leaked}")
