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


# --- the compiled CSV reader and writer (issue 37) and non-finite rows (issue 35) -------------

def _general(path):
    from palpate.io import imu_csv

    text = path.read_bytes().decode("utf-8-sig").replace("\r\n", "\n")
    return imu_csv._read_general(text, path.name)


@pytest.mark.parametrize("newline, bom", [("\n", b""), ("\r\n", b"\xef\xbb\xbf")])
def test_fast_reader_reads_exactly_what_the_general_reader_reads(tmp_path, newline, bom):
    from palpate.io import imu_csv

    rng = np.random.default_rng(7)
    values = rng.standard_normal((300, 9)) * 10.0 ** rng.uniform(-25, 25, (300, 9))
    formats = ["%.9g", "%.17g", "%r", "%.3e", "%f", "%.15g", "%.1E"]
    lines = ["t,ax,ay,az,gx,gy,gz,mx,my,mz"]
    for k, row in enumerate(values):
        fmt = formats[k % len(formats)]
        lines.append(",".join([repr(k * 0.01)] + [fmt % float(v) for v in row]))
    lines.append("3.5,nan,inf,-inf,1e308,1E5,+3.5,.5,5.,-0")  # Python float()'s other spellings
    path = tmp_path / "imu.csv"
    path.write_bytes(bom + newline.join(lines).encode() + newline.encode())
    assert imu_csv._read_fast(path.read_bytes().removeprefix(b"\xef\xbb\xbf")) is not None
    t, cols, at = imu_csv.read_imu_csv(path, with_lines=True)
    t2, cols2, at2 = _general(path)
    np.testing.assert_array_equal(t, t2)
    np.testing.assert_array_equal(at, at2)
    for c in cols2:  # bit for bit, signs of zero and NaN included
        assert cols[c].tobytes() == cols2[c].tobytes(), c


@pytest.mark.parametrize("text", [
    "t,ax,ay,az,gx,gy,gz\n0,0,0,9.8,0,0,0\n\n0.01,0,0,9.8,0,0,0\n",  # a blank line
    "t,ax,ay,az,gx,gy,gz\n0,0,0,9.8,0,0,0\n0.01,0,0,9.8,0,0,\n",  # an empty field
    't,ax,ay,az,gx,gy,gz\n0,0,0,9.8,0,0,"0"\n',  # quotes
    "t,ax,ay,az,gx,gy,gz\n0,0,0,9.8, 0 ,0,0\n0.01,0,0,9.8,0,0,0\n",  # spaces
])
def test_files_outside_the_plain_form_go_through_the_general_reader(tmp_path, text):
    from palpate.errors import InputError
    from palpate.io import imu_csv

    path = tmp_path / "imu.csv"
    path.write_text(text)
    try:
        expected = _general(path)
    except InputError as error:
        with pytest.raises(InputError, match=str(error).split(":")[0]):
            imu_csv.read_imu_csv(path)
        return
    got = imu_csv.read_imu_csv(path, with_lines=True)
    np.testing.assert_array_equal(got[0], expected[0])
    np.testing.assert_array_equal(got[2], expected[2])


def test_quaternion_writer_is_exactly_printf_12g():
    from palpate.io import imu_csv

    rng = np.random.default_rng(3)
    v = np.concatenate([
        rng.uniform(-1.0, 1.0, 20000),
        10.0 ** rng.uniform(-14, 14, 20000) * rng.choice([-1.0, 1.0], 20000),
        np.arange(5000) / 285.714,
        # exact decimal ties in the 13th digit (printf rounds the binary value: half to even)
        (np.floor(rng.uniform(1e11, 1e12, 5000)) + 0.5) / 10.0 ** rng.integers(0, 22, 5000),
        [0.5, 0.125, 2.5, 1e-5, 1e-4, 9.999999999995e-5, 999999999999.5, 99999999999.95, 1e11,
         1e-11, 1.0000000000005, -0.0, 0.0, np.nan, np.inf, -np.inf, 1e-300, 5e-324, 1e308],
    ])
    v = v[: len(v) // 5 * 5].reshape(-1, 5)
    text = imu_csv.format_quaternions(v[:, 0], v[:, 1:])
    assert text == "t,qw,qx,qy,qz\n" + "".join(
        "%.12g,%.12g,%.12g,%.12g,%.12g\n" % tuple(r) for r in v.tolist())


def test_non_finite_rows_are_named_and_skipped_as_documented(tmp_path, capsys):
    rows = ["t,ax,ay,az,gx,gy,gz,mx,my,mz"]
    for k in range(20):
        rows.append(f"{k * 0.01:g},0.1,0,9.8,0.2,0,0.1,20,0,-40")
    rows[4] = "0.03,0.1,0,9.8,1e308,0,0.1,20,0,-40"  # gyroscope beyond any float's rotation
    rows[7] = "0.06,nan,0,9.8,0.2,0,0.1,20,0,-40"
    rows[9] = "0.08,0.1,0,9.8,0.2,inf,0.1,20,0,1e200"
    path = tmp_path / "imu.csv"
    path.write_text("\n".join(rows) + "\n")
    assert main(["fuse", str(path), "--rate", "100"]) == 0
    captured = capsys.readouterr()
    q = np.array([[float(v) for v in line.split(",")] for line in captured.out.splitlines()[1:]])
    assert np.all(np.isfinite(q))
    err = captured.err
    assert "2 of 20 rows have a gyroscope (gx, gy, gz) reading that is NaN, inf or beyond" in err
    assert "(lines 5, 10)" in err
    assert "1 of 20 rows have an accelerometer" in err and "(line 8)" in err
    assert "1 of 20 rows have a magnetometer" in err and "(line 10)" in err
    # 1e308 is skipped exactly like a missing (nan) reading, not frozen: same output
    path.write_text("\n".join(rows).replace("1e308", "nan") + "\n")
    assert main(["fuse", str(path), "--rate", "100"]) == 0
    q_nan = np.array([[float(v) for v in line.split(",")]
                      for line in capsys.readouterr().out.splitlines()[1:]])
    np.testing.assert_array_equal(q, q_nan)
    assert not np.array_equal(q[3, 1:], q[2, 1:])  # line 5: the correction still ran


def test_compiled_modules_are_keyed_by_their_code_and_can_be_disabled(monkeypatch):
    from palpate import compiled
    from palpate.io import imu_csv

    kernels = {"format_rows": (imu_csv._format_rows, "i8(f8[:, :], u1[:], i8[:], u1[:])")}
    other = {"format_rows": (imu_csv._parse_rows, "i8(f8[:, :], u1[:], i8[:], u1[:])")}
    assert compiled._key("x", kernels) != compiled._key("x", other)
    assert compiled._key("x", kernels) == compiled._key("x", dict(kernels))
    monkeypatch.setenv(compiled.DISABLE_ENV, "1")
    assert compiled.load("palpate.io.imu_csv", kernels) is None
