"""``palpate estimate``: outputs, method choice, and every bad-input error naming the file line."""

import json

import numpy as np
import pytest

from palpate.cli import main
from palpate.errors import InputError
from palpate.io.contacts import read_contacts

HEADER = "line,index,x,y,z,nx,ny,nz,t"


def bump(x, y):
    return 0.02 * np.exp(-((x - 0.15) ** 2 + y ** 2) / (2 * 0.04 ** 2))


def rows(lines=4, points=4):
    out = []
    for a, y in enumerate(np.linspace(-0.06, 0.06, lines)):
        for b, x in enumerate(np.linspace(0.09, 0.21, points)):
            z = bump(x, y)
            gx, gy = -z * (x - 0.15) / 0.04 ** 2, -z * y / 0.04 ** 2
            n = np.array([-gx, -gy, 1.0]) / np.linalg.norm([-gx, -gy, 1.0])
            out.append(f"{a},{b},{x:.9f},{y:.9f},{z:.9f},{n[0]:.9f},{n[1]:.9f},{n[2]:.9f},0.5")
    return out


def write(tmp_path, lines, header=HEADER, name="contacts.csv"):
    path = tmp_path / name
    path.write_text("\n".join([header] + lines) + "\n")
    return path


def test_writes_the_three_outputs(tmp_path, capsys):
    csv_path = write(tmp_path, rows(4, 5))
    out = tmp_path / "out"
    assert main(["estimate", str(csv_path), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    patches = json.loads((out / "patches.json").read_text())
    obj = (out / "surface.obj").read_text().splitlines()
    assert summary["method"] == "gp" and summary["contacts"] == 20 and summary["patches"] == 12
    assert len(patches["patches"]) == 12
    assert np.array(patches["patches"][0]["net"]).shape == (3, 3, 3)
    verts = np.array([[float(v) for v in line.split()[1:]] for line in obj
                      if line.startswith("v ")])
    assert summary["mesh"]["vertices"] == len(verts)
    # Metres, frame W: the mesh spans the probed rectangle and the bump's heights.
    assert verts[:, 0].min() == pytest.approx(0.09, abs=1e-6)
    assert verts[:, 2].max() == pytest.approx(0.02, abs=2e-4)
    assert "surface.obj" in capsys.readouterr().out


@pytest.mark.parametrize("method", ["thesis-highest", "thesis-m2", "thesis-literal-m4"])
def test_thesis_methods_write_their_control_nets(tmp_path, method):
    out = tmp_path / "out"
    assert main(["estimate", str(write(tmp_path, rows(3, 3))), "--method", method,
                 "--out", str(out)]) == 0
    patches = json.loads((out / "patches.json").read_text())
    assert patches["method"] == method and len(patches["patches"]) == 4
    assert json.loads((out / "summary.json").read_text())["method"] == method


def test_columns_in_any_order_and_extra_columns_are_accepted(tmp_path):
    good = rows(2, 2)
    reordered = []
    for r in good:
        f = r.split(",")
        reordered.append(",".join(["x"] + [f[2], f[3], f[4], f[0], f[1], f[7], f[6], f[5]]))
    path = write(tmp_path, reordered, header="label,x,y,z,line,index,nz,ny,nx")
    p, n, lines, idx, where = read_contacts(path)
    assert p.shape == (4, 3) and where == [2, 3, 4, 5]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)


def break_row(row, field, value):
    f = row.split(",")
    f[HEADER.split(",").index(field)] = value
    return ",".join(f)


def zero_normal(row):
    return break_row(break_row(break_row(row, "nx", "0"), "ny", "0"), "nz", "0")


@pytest.mark.parametrize("mutate,line,message", [
    (lambda r: [*r[:3], zero_normal(r[3]), *r[4:]], 5, "is zero"),
    (lambda r: [*r[:5], break_row(r[5], "nz", "2.0"), *r[6:]], 7, "not 1"),
    (lambda r: [*r[:2], break_row(r[2], "z", "nan"), *r[3:]], 4, "z is nan"),
    (lambda r: [*r[:6], break_row(r[6], "x", "abc"), *r[7:]], 8, "not a number"),
    (lambda r: [*r[:1], break_row(r[1], "line", "1.5"), *r[2:]], 3, "not an integer"),
    (lambda r: [*r[:4], r[4].rsplit(",", 3)[0], *r[5:]], 6, "fields"),
    (lambda r: [*r, r[0]], 18, "also on line 2"),
], ids=["zero-normal", "non-unit-normal", "nan", "not-a-number", "bad-line", "short-row",
        "duplicate"])
def test_bad_rows_name_the_file_line(tmp_path, mutate, line, message):
    path = write(tmp_path, mutate(rows(4, 4)))
    with pytest.raises(InputError) as info:
        read_contacts(path)
    assert f"contacts.csv line {line}:" in str(info.value)
    assert message in str(info.value)


def test_missing_column(tmp_path):
    path = write(tmp_path, [r.rsplit(",", 2)[0] for r in rows(2, 2)],
                 header="line,index,x,y,z,nx,ny")
    with pytest.raises(InputError, match=r"line 1: the header has no column nz"):
        read_contacts(path)


def test_too_few_lines_and_single_point_lines(tmp_path):
    one_line = [r for r in rows(3, 3) if r.startswith("0,")]
    with pytest.raises(InputError, match="1 survey line"):
        read_contacts(write(tmp_path, one_line))
    lonely = rows(3, 3)[:7]                   # line 2 has one point, on file line 8
    with pytest.raises(InputError, match=r"contacts.csv line 8: survey line 2 has a single"):
        read_contacts(write(tmp_path, lonely))


def test_an_error_leaves_nothing_written(tmp_path, capsys):
    out = tmp_path / "out"
    bad = rows(3, 3)
    bad[4] = break_row(bad[4], "ny", "inf")
    assert main(["estimate", str(write(tmp_path, bad)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "contacts.csv line 6" in err and "Traceback" not in err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["contacts.csv"]


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_contacts(tmp_path / "nope.csv")
