"""``palpate fuse``: the bundled sample file, 6- and 9-axis, errors naming line and column, and
nothing written on failure."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from palpate.cli import main
from palpate.io.imu_csv import read_imu_csv
from palpate.systems import madgwick

RATE = 285.714


@pytest.fixture(scope="module")
def sample(repo_root):
    return repo_root / "data" / "broad" / "imu_sample.csv"


def read_q(path):
    lines = path.read_text().splitlines()
    assert lines[0] == "t,qw,qx,qy,qz"
    return np.loadtxt(path, delimiter=",", skiprows=1)


def test_fuses_the_sample_like_the_core(sample, tmp_path):
    out = tmp_path / "q.csv"
    args = ["fuse", str(sample), "--rate", str(RATE), "--zeta", "0.01", "--out", str(out)]
    assert main(args) == 0
    got = read_q(out)
    t, cols = read_imu_csv(sample)
    ref = madgwick.fuse(np.column_stack([cols["gx"], cols["gy"], cols["gz"]]),
                        np.column_stack([cols["ax"], cols["ay"], cols["az"]]),
                        np.column_stack([cols["mx"], cols["my"], cols["mz"]]),
                        rate_hz=RATE, beta=0.1, zeta=0.01)
    assert got.shape == (len(t), 5)
    np.testing.assert_allclose(got[:, 0], t, rtol=1e-11)
    np.testing.assert_allclose(got[:, 1:], ref.q_NS, atol=1e-11)  # 12 significant digits
    np.testing.assert_allclose(np.linalg.norm(got[:, 1:], axis=1), 1.0, atol=1e-11)


def test_without_magnetometer_columns_it_runs_six_axis(sample, tmp_path, capsys):
    rows = np.loadtxt(sample, delimiter=",", skiprows=1)[:500, :7]
    imu = tmp_path / "imu6.csv"
    # columns in another order than the default: the header decides
    imu.write_text("gx,gy,gz,t,ax,ay,az\n" + "\n".join(
        ",".join(repr(float(v)) for v in np.r_[r[4:7], r[0:4]]) for r in rows) + "\n")
    assert main(["fuse", str(imu), "--rate", str(RATE)]) == 0
    lines = capsys.readouterr().out.splitlines()
    got = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    ref = madgwick.fuse(rows[:, 4:7], rows[:, 1:4], None, rate_hz=RATE, beta=0.1)
    np.testing.assert_allclose(got[:, 1:], ref.q_NS, atol=1e-11)
    # the 6-axis vertical agrees with gravity: R_NS a_S points up
    from palpate.systems import quaternion as qt
    up = qt.rotate(ref.q_NS[-1], rows[-1, 1:4] / np.linalg.norm(rows[-1, 1:4]))
    assert up[2] > np.cos(np.radians(5))


def test_still_calibration_option(sample, tmp_path):
    out = tmp_path / "q.csv"
    # the sample's first 4 s are at rest
    assert main(["fuse", str(sample), "--rate", str(RATE), "--still", "3", "--out", str(out)]) == 0
    moving = tmp_path / "q2.csv"
    assert main(["fuse", str(sample), "--rate", str(RATE), "--still", "8", "--out",
                 str(moving)]) == 2
    assert not moving.exists()


def _write(tmp_path, text):
    path = tmp_path / "imu.csv"
    path.write_text(text)
    return path


GOOD = "t,ax,ay,az,gx,gy,gz\n0,0,0,9.8,0,0,0\n0.01,0,0,9.8,0,0,0\n0.02,0,0,9.8,0,0,0\n"


@pytest.mark.parametrize("text, args, expected", [
    (GOOD.replace("0.01,0,0,9.8,0,0,0", "0.01,0,0,9.8,0,abc,0"), [],
     "imu.csv line 3, column gy: column gy is 'abc', not a number"),
    (GOOD.replace("0.02,0,0,9.8,0,0,0", "0.02,0,0,9.8,0,0"), [],
     "imu.csv line 4: the row has 6 fields, the header 7"),
    (GOOD.replace("0.02,", "0.01,"), [], "imu.csv line 4, column t: t = 0.01 s does not increase"),
    (GOOD.replace("0.01,", "inf,"), [], "imu.csv line 3, column t"),
    (GOOD.replace("t,ax", "time,ax"), [], "imu.csv line 1: column 1 is named 'time'"),
    (GOOD.replace(",gz\n", ",gz,mx\n"), [], "magnetometer column(s) mx but not all three"),
    ("t,ax,ay,az,gx,gy\n", [], "the header has no column gz"),
    ("t,ax,ay,az,gx,gy,gz\n", [], "a header but no samples"),
    ("", [], "the file is empty"),
    (GOOD, ["--rate", "50"], "advance at 100 Hz but --rate is 50; pass --rate 100"),
    (GOOD, ["--rate", "0"], "option --rate: --rate is 0.0"),
    (GOOD, ["--rate", "100", "--beta", "nan"], "option --beta"),
])
def test_bad_input_names_where_and_writes_nothing(tmp_path, capsys, text, args, expected):
    path = _write(tmp_path, text)
    out = tmp_path / "q.csv"
    out.write_text("previous result\n")
    if "--rate" not in args:
        args = ["--rate", "100"] + args
    assert main(["fuse", str(path), *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert out.read_text() == "previous result\n"  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["imu.csv", "q.csv"]  # no temp file


def test_missing_file(tmp_path, capsys):
    assert main(["fuse", str(tmp_path / "nope.csv"), "--rate", "100"]) == 2
    assert "nope.csv: no such file" in capsys.readouterr().err


def test_nan_reading_is_a_missing_sample_not_an_error(tmp_path, capsys):
    path = _write(tmp_path, GOOD.replace("0.01,0,0,9.8,0,0,0", "0.01,nan,0,9.8,0,0,0"))
    assert main(["fuse", str(path), "--rate", "100"]) == 0
    q = np.array([[float(v) for v in line.split(",")]
                  for line in capsys.readouterr().out.splitlines()[1:]])
    assert np.all(np.isfinite(q))


def test_runs_as_the_installed_command(sample, tmp_path):
    out = tmp_path / "q.csv"
    proc = subprocess.run([sys.executable, "-m", "palpate", "fuse", str(sample), "--rate",
                           str(RATE), "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "2857 samples (9-axis)" in proc.stderr
    assert len(out.read_text().splitlines()) == 2858


def test_windows_line_endings_and_byte_order_mark(tmp_path, capsys):
    path = tmp_path / "imu.csv"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.replace("\n", "\r\n").encode())
    assert main(["fuse", str(path), "--rate", "100"]) == 0
    assert capsys.readouterr().out.splitlines()[0] == "t,qw,qx,qy,qz"
