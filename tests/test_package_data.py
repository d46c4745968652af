"""What an installed wheel holds (issue 29: firmware/ was not in it, so firmware_source() raised
FileNotFoundError; setuptools warned about ~215 data files of packages it was not told of).

The wheel's layout is rebuilt from pyproject.toml's own ``[tool.setuptools]`` tables (packages,
package-dir, package-data) in a temporary site directory, and a fresh interpreter that sees
only that copy of palpate reads the firmware and the bundled data from it."""

from __future__ import annotations

import fnmatch
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _source_dir(package: str) -> Path:
    """The folder setuptools takes ``package`` from (the longest package-dir prefix)."""
    mapping = CONFIG["package-dir"]
    parts = package.split(".")
    for k in range(len(parts), 0, -1):
        head = ".".join(parts[:k])
        if head in mapping:
            return ROOT / mapping[head] / Path(*parts[k:])
    return ROOT / Path(*parts)


def _package_data_globs(package: str) -> list[str]:
    """File-name patterns of the package-data that applies to files of ``package`` (its own
    entry or, through ``**/`` globs, an enclosing package's)."""
    out = []
    for owner, globs in CONFIG.get("package-data", {}).items():
        if package == owner or package.startswith(owner + "."):
            out += [g.split("/")[-1] for g in globs]
    return out


def test_every_data_folder_is_a_listed_package():
    """setuptools installs data only from listed packages and warns for the rest."""
    listed = set(CONFIG["packages"])
    for package in listed:
        assert _source_dir(package).is_dir(), package
    for top in ("palpate.data", "palpate.models"):
        for folder in _source_dir(top).rglob("*"):
            hidden = any(part.startswith(".")     # tool caches (.ruff_cache): not data
                         for part in folder.relative_to(_source_dir(top)).parts)
            if folder.is_dir() and folder.name != "__pycache__" and not hidden and any(
                    f.is_file() for f in folder.iterdir()):
                name = top + "." + ".".join(folder.relative_to(_source_dir(top)).parts)
                assert name in listed, f"{name} holds files but is not in packages"


@pytest.mark.slow
def test_firmware_and_data_found_in_the_installed_layout(tmp_path):
    site = tmp_path / "site"
    for package in CONFIG["packages"]:
        src, dst = _source_dir(package), site / Path(*package.split("."))
        dst.mkdir(parents=True, exist_ok=True)
        globs = ["*.py"] + _package_data_globs(package)
        for f in src.iterdir():
            if f.is_file() and any(fnmatch.fnmatch(f.name, g) for g in globs):
                shutil.copy2(f, dst / f.name)
    assert (site / "palpate" / "firmware" / "code.py").is_file()
    code = ("import palpate, palpate.hardware.module_sim as m;"
            "assert palpate.__file__.startswith(%r), palpate.__file__;"
            "src = m.firmware_source({'RATE_HZ': 50}); assert 'RATE_HZ = 50' in src;"
            "from palpate.models.surfaces import get_surface; get_surface('ycb_soup_can');"
            "print('ok')" % str(site))
    env = {**os.environ, "PYTHONPATH": str(site)}
    # -S keeps the editable install's path hook away; the dependencies come from the venv's
    # site-packages, appended after the copy.
    deps = [p for p in sys.path if p.endswith("site-packages")]
    code = "import sys; sys.path[1:1] = %r; " % deps + code
    done = subprocess.run([sys.executable, "-S", "-c", code], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]
