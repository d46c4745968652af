"""The rows ``palpate deploy`` records (palpate.io.recorded_rows): counted, resumed in their own
layout, a torn last row cut and redone, damaged, foreign or duplicate rows refused with the row
named, and ``palpate estimate`` reading them."""

from __future__ import annotations

import pytest

from palpate.cli import main
from palpate.io.recorded_rows import read_recorded


def _log(path, header, rows):
    from palpate.io.append_log import AppendLog

    with AppendLog(path, header=header, checked=True) as log:
        for row in rows:
            log.write_line(row)


def _grid(lines, points):
    from types import SimpleNamespace

    # The targets of CONTACT_ROWS: x = 0.1 + 0.1 index, y = 0.02 line [m].
    return [SimpleNamespace(line=a, index=i, x=0.1 + 0.1 * i, y=0.02 * a)
            for a in range(lines) for i in range(points)]


# line,index,x,y,z,nx,ny,nz,t,settle_s,quality (the crc column is added by the log)
CONTACT_ROWS = ["0,0,0.100000,0.000000,0.020000,0.000000,0.000000,1.000000,3.000,0.200,ok",
                "0,1,0.200000,0.000000,0.020000,0.000000,0.000000,1.000000,5.000,0.210,ok",
                "1,0,0.100000,0.020000,0.021000,0.000000,0.000000,1.000000,7.000,0.200,ok",
                "1,1,0.200000,0.020000,0.021000,0.000000,0.000000,1.000000,9.000,0.230,ok"]


def test_read_recorded_counts_contacts_and_misses(tmp_path):
    from palpate.io.recorded_rows import CONTACT_HEADER, MISS_HEADER

    _log(tmp_path / "contacts.csv", CONTACT_HEADER, CONTACT_ROWS[:2])
    _log(tmp_path / "misses.csv", MISS_HEADER, ["1,0,no contact,9.0"])
    rows, done = read_recorded(tmp_path, _grid(2, 2))
    assert len(rows) == 2 and done == {(0, 0), (0, 1), (1, 0)}
    assert rows[0][:3] == ("0", "0", "0.100000")  # the check column is not a data cell


def test_a_directory_recorded_before_the_quality_column_resumes_in_its_own_layout(tmp_path):
    from palpate.io.recorded_rows import LEGACY_CONTACT_HEADER, contact_header
    from palpate.io.contacts import read_contacts

    assert contact_header(tmp_path) == "line,index,x,y,z,nx,ny,nz,t,settle_s,quality,crc"
    _log(tmp_path / "contacts.csv", LEGACY_CONTACT_HEADER,
         [r.rsplit(",", 1)[0] for r in CONTACT_ROWS])
    assert contact_header(tmp_path) == LEGACY_CONTACT_HEADER
    rows, done = read_recorded(tmp_path, _grid(2, 2))
    assert len(rows) == 4 and done == {(0, 0), (0, 1), (1, 0), (1, 1)}
    assert list(read_contacts(tmp_path / "contacts.csv", quality=True)[5]) == ["ok"] * 4


def test_a_torn_last_row_is_cut_kept_aside_and_its_probe_redone(tmp_path):
    from palpate.io.recorded_rows import CONTACT_HEADER
    from palpate.io.append_log import with_crc

    path = tmp_path / "contacts.csv"
    _log(path, CONTACT_HEADER, CONTACT_ROWS[:2])
    whole = path.read_bytes()
    # Every way a crash can tear the third row: any prefix of it, with or without its newline
    # cut off (but not the complete row).
    third = (with_crc(CONTACT_ROWS[2]) + "\n").encode()
    for cut in range(1, len(third) - 1):
        path.write_bytes(whole + third[:cut])
        rows, done = read_recorded(tmp_path, _grid(2, 2), cut=True)
        assert done == {(0, 0), (0, 1)} and len(rows) == 2, cut
        assert path.read_bytes() == whole  # cut back to the last whole row
        assert (tmp_path / "contacts.csv.torn").read_bytes().endswith(third[:cut] + b"\n")
    # Without cut (a dry run) the torn row is not counted and the file is left alone.
    path.write_bytes(whole + third[:10])
    assert read_recorded(tmp_path, _grid(2, 2))[1] == {(0, 0), (0, 1)}
    assert path.read_bytes() == whole + third[:10]


def test_damaged_foreign_or_duplicate_rows_are_refused_with_the_row_named(tmp_path):
    from palpate.io.recorded_rows import CONTACT_HEADER
    from palpate.errors import InputError
    from palpate.io.append_log import with_crc

    path = tmp_path / "contacts.csv"
    _log(path, CONTACT_HEADER, CONTACT_ROWS[:3])
    text = path.read_text()
    # A digit changed in a middle row (not a crash: the file was edited or the disk failed).
    path.write_text(text.replace("0.200000,0.000000,0.020000", "0.200000,0.000000,0.030000"))
    with pytest.raises(InputError, match=r"contacts.csv line 3: .*fails its check column"):
        read_recorded(tmp_path, _grid(2, 2))
    # A whole, valid row of a probe this survey never planned (another survey's).
    path.write_text(text + with_crc("7,3,0.1,0.0,0.02,0,0,1,3.0") + "\n")
    with pytest.raises(InputError, match=r"line 5: probe line 7, index 3 is not in this survey"):
        read_recorded(tmp_path, _grid(2, 2))
    # A valid row of a planned probe, but far from its target (another region's survey).
    path.write_text(text + with_crc("1,1,0.25,0.06,0.02,0,0,1,3.0") + "\n")
    with pytest.raises(InputError, match=r"line 5: the contact at \(0.2500, 0.0600\) m lies 64 mm"):
        read_recorded(tmp_path, _grid(2, 2))
    # The same probe twice.
    path.write_text(text + with_crc(CONTACT_ROWS[0]) + "\n")
    with pytest.raises(InputError, match=r"line 5: probe line 0, index 0 is recorded twice"):
        read_recorded(tmp_path, _grid(2, 2))
    # A file of another format (an older deploy, another program).
    path.write_text("line,index,x,y,z,nx,ny,nz,t\n0,0,0.1,0,0.02,0,0,1,3.0\n")
    with pytest.raises(InputError, match=r"line 1: the header is"):
        read_recorded(tmp_path, _grid(2, 2))
    path.write_bytes(text.encode() + b"0,1,\xff\xfe,0\n0,1\n")
    with pytest.raises(InputError, match="not UTF-8"):
        read_recorded(tmp_path, _grid(2, 2))


def test_estimate_reads_deploys_checked_rows_and_refuses_a_torn_one(tmp_path, capsys):
    from palpate.io.recorded_rows import CONTACT_HEADER

    path = tmp_path / "contacts.csv"
    _log(path, CONTACT_HEADER, CONTACT_ROWS)
    assert main(["estimate", str(path), "--method", "thesis-highest", "--out",
                 str(tmp_path / "e")]) == 0
    assert (tmp_path / "e" / "surface.obj").exists()
    path.write_text(path.read_text()[:-7])  # the last row torn by a crash
    assert main(["estimate", str(path), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert "contacts.csv line 5: the row is incomplete" in err and "--resume" in err
    assert not (tmp_path / "f").exists()

