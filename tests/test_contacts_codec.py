"""palpate.io.contacts is the one contacts codec: what it writes it reads back (issue 38 item 1)."""

import numpy as np
import pytest

from palpate.io.append_log import with_crc
from palpate.io.contacts import (COLUMNS, NUMBER_FORMAT, contact_values, contacts_text,
                                 format_row, read_columns, read_contacts, write_contacts)
from palpate.systems.contact import Contact


def _contacts():
    rng = np.random.default_rng(3)
    out = []
    for a in range(3):
        for b in range(3):
            n = np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), 1.0])
            out.append(Contact(a, b, np.array([0.13 + 0.01 * b, -0.02 + 0.01 * a,
                                               0.02 + rng.normal(0, 1e-3)]),
                               n / np.linalg.norm(n), t=10.0 + a + 0.1 * b, settle_s=0.137,
                               quality=("ok", "bridged", "edge")[b]))
    return out


def test_round_trip_points_normals_quality_and_truth(tmp_path):
    contacts = _contacts()
    columns = COLUMNS + ("t", "settle_s", "quality", "patches", "z_surface", "truth")
    rows = [contact_values(c, COLUMNS + ("t", "settle_s", "quality"))
            + [k % 3, 0.02 + 1e-4 * k, "ok"] for k, c in enumerate(contacts)]
    path = write_contacts(tmp_path / "contacts.csv", columns, rows)
    p, n, lines, idx, _, q = read_contacts(path, quality=True)
    # 9 significant digits: a relative error of 5e-10 at most (under a nanometre at 0.4 m).
    assert np.allclose(p, [c.p_W for c in contacts], rtol=5e-9, atol=0)
    assert np.allclose(n, [c.n_W for c in contacts], rtol=0, atol=5e-9)
    assert list(q) == [c.quality for c in contacts]
    assert list(lines) == [c.line for c in contacts] and list(idx) == [c.index for c in contacts]
    extra = read_columns(path, ("t", "patches", "z_surface", "truth", "absent"))
    assert "absent" not in extra
    assert np.allclose(extra["t"], [c.t for c in contacts], rtol=5e-9)
    assert list(extra["patches"]) == [k % 3 for k in range(9)]
    assert list(extra["truth"]) == ["ok"] * 9


def test_one_number_format_and_nan():
    assert NUMBER_FORMAT == ".9g"
    assert format_row([1, 2, 0.1234567891234, float("nan"), "ok"]) == "1,2,0.123456789,nan,ok"
    with pytest.raises(ValueError):
        format_row(["a,b"])
    with pytest.raises(ValueError):
        contacts_text(("x", "y"), [])


def test_deploy_rows_are_the_codec_and_read_back(tmp_path):
    from palpate.io.recorded_rows import CONTACT_HEADER, contact_row

    contacts = _contacts()
    body = "".join(with_crc(contact_row(c)) + "\n" for c in contacts)
    path = tmp_path / "contacts.csv"
    path.write_text(CONTACT_HEADER + "\n" + body)
    assert contact_row(contacts[0]) == format_row(contact_values(contacts[0],
                                                                 CONTACT_HEADER.split(",")[:-1]))
    p, _, _, _, _, q = read_contacts(path, quality=True)
    assert np.allclose(p, [c.p_W for c in contacts], rtol=5e-9, atol=0)
    assert list(q) == [c.quality for c in contacts]
