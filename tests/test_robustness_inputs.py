"""Every bad input of the issue's "exit 70" list is a sentence, exit 2 (issue 35, item 6).

A mesh of one degenerate triangle (QhullError), a flat open mesh (trimesh needing networkx, not
installed), an --out component over 255 bytes, ``--out '~nosuchuser/x'``, a lock that is a
directory, a binary --calibration file, ``texture generate --seed -1``; ``palpate estimate``
on a named pipe must not hang.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palpate.app.resting_poses import stable_orientations
from palpate.errors import InputError
from palpate.outputs import NAME_MAX, user_path
from palpate.cli import EXIT_BUG
from tests.test_robustness import call

DEGENERATE = "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"
FLAT = "v 0.1 -0.05 0\nv 0.2 -0.05 0\nv 0.2 0.05 0\nv 0.1 0.05 0\nf 1 2 3\nf 1 3 4\n"


def _case(tmp_path, case):
    if case == "degenerate mesh":
        (tmp_path / "m.obj").write_text(DEGENERATE)
        return ["simulate", "--surface-mesh", str(tmp_path / "m.obj"), "--dry-run"], "no volume"
    if case == "flat mesh":
        (tmp_path / "m.obj").write_text(FLAT)
        return ["simulate", "--surface-mesh", str(tmp_path / "m.obj"), "--dry-run"], "one plane"
    if case == "long name":
        return (["simulate", "--dry-run", "--out", str(tmp_path / ("a" * 300) / "x")],
                "above the filesystem's limit of 255")
    if case == "unknown user":
        return ["simulate", "--dry-run", "--out", "~nosuchuser/x"], "is not known"
    if case == "lock directory":
        (tmp_path / "o" / ".palpate.lock").mkdir(parents=True)
        return ["simulate", "--grid", "2x2", "--out", str(tmp_path / "o")], "is a directory"
    if case == "binary calibration":
        (tmp_path / "c.yaml").write_bytes(bytes(range(256)) * 8)
        return (["simulate", "--calibration", str(tmp_path / "c.yaml"), "--dry-run"],
                "is not UTF-8")
    if case == "negative seed":
        return (["texture", "generate", "--seed", "-1", "--trials", "1", "--out",
                 str(tmp_path / "g")], "--seed is -1")
    if case == "named pipe":
        os.mkfifo(tmp_path / "pipe")
        return ["estimate", str(tmp_path / "pipe"), "--out", str(tmp_path / "e")], "named pipe"
    raise AssertionError(case)


CASES = ["degenerate mesh", "flat mesh", "long name", "unknown user", "lock directory",
         "binary calibration", "negative seed", "named pipe"]


@pytest.mark.parametrize("case", CASES)
def test_each_exit_70_of_the_issue_is_a_sentence(tmp_path, monkeypatch, case):
    monkeypatch.chdir(tmp_path)
    argv, message = _case(tmp_path, case)
    rc, _, err = call(argv)
    assert rc != EXIT_BUG and "Traceback" not in err, err
    assert rc == 2 and message in err, err
    assert not (tmp_path / "~nosuchuser").exists()  # never a folder named after the user


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 600), depth=st.integers(0, 3))
def test_a_path_component_over_name_max_is_named_with_the_limit(n, depth):
    path = "/tmp/" + "/".join(["d"] * depth + ["x" * n])
    if n <= NAME_MAX:
        assert user_path(path) == __import__("pathlib").Path(path)
    else:
        with pytest.raises(InputError, match=f"{n} bytes long, above the filesystem's limit"):
            user_path(path)


@settings(max_examples=20, deadline=None)
@given(name=st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_", min_size=12,
                    max_size=20))
def test_an_unknown_user_is_a_sentence_never_a_literal_folder(name):
    with pytest.raises(InputError, match="is not known on this machine"):
        user_path(f"~zz{name}/out")


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(rank=st.integers(0, 2), n=st.integers(1, 40), seed=st.integers(0, 1000))
def test_vertices_without_a_volume_are_a_sentence(rank, n, seed):
    """Points, lines and planes in any orientation: never a QhullError or a missing module."""
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.normal(size=(3, 3)))[0][:, :rank]
    V = rng.normal(size=(n, rank)) @ basis.T * 0.05 + rng.normal(size=3) * 0.1 \
        if rank else np.tile(rng.normal(size=3), (n, 1))
    with pytest.raises(InputError, match="no volume"):
        stable_orientations(V, where="--surface-mesh m.obj")


def test_a_closed_mesh_still_rests_on_a_face():
    cube = np.array([[x, y, z] for x in (0, 0.05) for y in (0, 0.05) for z in (0, 0.05)])
    poses = stable_orientations(cube)
    assert poses and abs(poses[0]["com_height"] - 0.025) < 1e-9


def test_a_named_pipe_as_any_input_is_a_sentence_not_a_hang(tmp_path):
    """Found by tools/adversarial.py: fuse and texture classify waited on a pipe forever."""
    from palpate.io.recordings import read_recording

    os.mkfifo(tmp_path / "pipe")
    rc, _, err = call(["fuse", str(tmp_path / "pipe"), "--rate", "100"])
    assert rc == 2 and "named pipe" in err, err
    with pytest.raises(InputError, match="named pipe"):
        read_recording(tmp_path / "pipe")  # what texture classify reads
    rc, _, err = call(["texture", "classify", str(tmp_path / "pipe"), str(tmp_path / "x.csv")])
    assert rc == 2 and "named pipe" in err, err  # the model itself a pipe


def test_a_fuse_output_name_over_255_bytes_is_a_sentence(tmp_path):
    """Found by tools/adversarial.py: exit 70 (is_dir() on a name too long)."""
    (tmp_path / "imu.csv").write_text("t_s,ax,ay,az,gx,gy,gz\n0,0,0,9.8,0,0,0\n"
                                      "0.01,0,0,9.8,0,0,0\n")
    rc, _, err = call(["fuse", str(tmp_path / "imu.csv"), "--rate", "100", "--out",
                       str(tmp_path / ("a" * 300 + ".csv"))])
    assert rc == 2 and "above the filesystem's limit of 255" in err, err
