"""No command writes into another command's outputs at any depth (issue 35, item 1).

A deploy's and a simulate's directory hold recorded streams (``streams/``) and reports
(``report/``) below their top level: every command's output, a file or a directory, at any depth
inside them is refused before any work with a sentence naming the owner, and nothing there
changes.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings, HealthCheck
from hypothesis import strategies as st

from palpate.cli import EXIT_BUG
from palpate.fileio import atomic_output_dir
from palpate.outputs import check_not_inside_outputs, owned_ancestor
from palpate.errors import InputError
from tests.test_robustness import call, fresh, tree

CONTACTS = "line,index,x,y,z,nx,ny,nz\n" + "".join(
    f"{a},{b},{0.14 + 0.01 * b},{0.01 * a},0.03,0,0,1\n" for a in (0, 1) for b in (0, 1))
IMU = "t_s,ax,ay,az,gx,gy,gz\n" + "".join(f"{k / 100},0,0,9.81,0,0,0\n" for k in range(20))


def _survey(folder: Path, command: str) -> Path:
    with atomic_output_dir(folder, command=command) as tmp:
        (tmp / "contacts.csv").write_text(CONTACTS)
        if command == "palpate deploy":
            (tmp / "deploy.json").write_text("{}")
        (tmp / "streams").mkdir()
        (tmp / "streams" / "arm.csv").write_text("t_s\n0\n")
        (tmp / "streams" / "imu.csv").write_text(IMU)
        (tmp / "report").mkdir()
        (tmp / "report" / "metrics.json").write_text("{}")
    return folder


def test_an_owned_ancestor_is_found_at_any_depth(tmp_path):
    dep = _survey(tmp_path / "dep", "palpate deploy")
    assert owned_ancestor(dep) is None  # the directory itself is the claim's own check
    assert owned_ancestor(dep / "streams" / "imu.csv") == (dep.resolve(), "palpate deploy")
    assert owned_ancestor(dep / "a" / "b" / "c") == (dep.resolve(), "palpate deploy")
    with pytest.raises(InputError, match=r"holds the outputs of `palpate deploy`.*"
                                         r"data recorded on the arm"):
        check_not_inside_outputs(dep / "streams", command="palpate simulate")


SUBPATHS = st.lists(st.sampled_from(["streams", "report", "new", "a b", "contacts"]),
                    min_size=1, max_size=4).map("/".join)

COMMANDS = [
    # (argv with {out} the place, whether it is a file)
    (["fuse", "{imu}", "--rate", "100", "--out", "{out}.csv"]),
    (["estimate", "{contacts}", "--out", "{out}"]),
    (["texture", "generate", "--trials", "1", "--out", "{out}"]),
    (["texture", "train", "{set}", "--out", "{out}.json"]),
    (["simulate", "--grid", "2x2", "--dry-run", "--out", "{out}"]),
]


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(owner=st.sampled_from(["palpate deploy", "palpate simulate"]), sub=SUBPATHS,
       argv=st.sampled_from(COMMANDS))
def test_no_command_writes_inside_another_commands_outputs(tmp_path, owner, sub, argv):
    base = fresh(tmp_path)
    survey = _survey(base / "survey", owner)
    (base / "imu.csv").write_text(IMU)
    (base / "c.csv").write_text(CONTACTS)
    (base / "set" / "A").mkdir(parents=True)
    before = tree(survey)
    out = survey / sub
    rc, _, err = call([a.format(out=out, imu=base / "imu.csv", contacts=base / "c.csv",
                                set=base / "set") for a in argv])
    assert rc == 2 and rc != EXIT_BUG, err
    assert (f"holds the outputs of `{owner}`" in err or f"is an output of `{owner}`" in err) \
        and "Traceback" not in err, err  # the owner named either way
    assert tree(survey) == before  # nothing written, replaced or added
