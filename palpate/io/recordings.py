"""Recorded slides as data: one CSV per recording, labelled sets as folders (docs/texture.md).

A recording is a CSV file with a header: ``t_s`` (time [s], increasing) and one column per
channel. The survey streams' names say what a column holds (``ax_S_mps2, ay_S_mps2, az_S_mps2``
accelerometer in S [m/s^2]; ``gx_S_radps...`` gyroscope [rad/s]; ``mx_S_uT...`` magnetometer
[uT]; ``pressure_kPa`` barometer), ``x_E_m, y_E_m, z_E_m`` where the end effector E was in W
(base frame) [m], from which the slide's arc length and speed follow. Any other numeric column is
one more channel. Rows at one rate (a slower sensor's value held, as the streams are).

A labelled set is a folder with one sub-folder per label (``SET/B/*.csv``); a label folder may
hold session sub-folders (``SET/B/day1/*.csv``): evaluation then holds out whole sessions.
"""

from __future__ import annotations

import dataclasses
import io
import math
import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from palpate.errors import input_error
from palpate.fileio import atomic_write_text, check_user_file

TIME_COLUMN = "t_s"
POSITION_COLUMNS = ("x_E_m", "y_E_m", "z_E_m")
MIN_ROWS = 16


@dataclasses.dataclass
class Recording:
    """One recording: t (n,) [s]; columns name -> (n,) values (positions included)."""

    path: Path
    t: np.ndarray
    columns: dict[str, np.ndarray]

    @property
    def channels(self) -> list[str]:
        """The channel names (every column but the positions), in file order."""
        return [c for c in self.columns if c not in POSITION_COLUMNS]

    @property
    def has_positions(self) -> bool:
        return all(c in self.columns for c in POSITION_COLUMNS)

    @property
    def rate_hz(self) -> float:
        return 1.0 / float(np.median(np.diff(self.t)))

    def resampled(self, channels: Sequence[str], rate_hz: float):
        """(t (m,) [s], X (m, C) of ``channels`` in order, p_WE (m, 3) [m] or None) linearly
        interpolated on a uniform grid at ``rate_hz`` over the recording's span. A missing
        channel is an InputError naming the file and the channels it has."""
        missing = [c for c in channels if c not in self.columns]
        if missing:
            raise input_error(f"has no column {', '.join(missing)}", where=str(self.path),
                              fix=f"its columns are {', '.join(self.columns)}; record those "
                                  "channels or train with --channels it has")
        dt = np.diff(self.t)
        if abs(rate_hz * float(np.median(dt)) - 1.0) < 1e-9 and np.ptp(dt) < 1e-3 / rate_hz:
            # Already uniform at that rate: the samples as they are (interpolating between
            # nearly coincident times would split every step of a held channel in two).
            X = np.column_stack([self.columns[c] for c in channels])
            p = (np.column_stack([self.columns[c] for c in POSITION_COLUMNS])
                 if self.has_positions else None)
            return self.t.copy(), X, p
        t = np.arange(self.t[0], self.t[-1] + 0.5 / rate_hz, 1.0 / rate_hz)
        t = t[t <= self.t[-1] + 1e-12]
        X = np.column_stack([np.interp(t, self.t, self.columns[c]) for c in channels])
        p = (np.column_stack([np.interp(t, self.t, self.columns[c]) for c in POSITION_COLUMNS])
             if self.has_positions else None)
        return t, X, p


#: Largest magnitude a recording's value may have: SI readings of the module (m/s^2, rad/s, uT,
#: kPa, m) and clocks (epoch seconds 1.8e9) stay far below it, and the features square the
#: values (1e308 gave a model of 4,538 NaNs).
MAX_ABS_VALUE = 1e12


def read_recording(path: str | Path) -> Recording:
    """Read one recording CSV; every defect is an InputError naming file, line and column."""
    path = Path(path)
    if path.exists():  # a pipe or a device would be waited on forever: a sentence instead
        check_user_file(path, fix="give a recording CSV file (palpate texture record/generate)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise input_error(f"cannot be read ({e})", where=str(path),
                          fix="give a readable UTF-8 CSV recording") from None
    first = text.split("\n", 1)[0]
    header = [h.strip() for h in first.split(",")]
    if header[0] == TIME_COLUMN and len(set(header)) == len(header) and all(header):
        data = _parse_fast(text, len(header))
        if data is not None and _positions_ok(header):
            return Recording(path=path, t=data[:, 0],
                             columns={h: data[:, j] for j, h in enumerate(header) if j > 0})
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise input_error("is empty", where=f"{path} line 1",
                          fix=f"write a header line starting with {TIME_COLUMN}")
    header = [h.strip() for h in lines[0].split(",")]
    if header[0] != TIME_COLUMN:
        raise input_error(f"the first column is {header[0]!r}, not {TIME_COLUMN!r}",
                          where=f"{path} line 1 column 1",
                          fix=f"put the time in seconds first, named {TIME_COLUMN}")
    seen = set()
    for j, h in enumerate(header):
        if not h or h in seen:
            raise input_error(f"column {j + 1} is {'unnamed' if not h else 'a repeated ' + h!r}",
                              where=f"{path} line 1 column {j + 1}",
                              fix="give every column one distinct name")
        seen.add(h)
    pos = [c for c in POSITION_COLUMNS if c in seen]
    if pos and len(pos) != 3:
        raise input_error(f"has {', '.join(pos)} but not all of {', '.join(POSITION_COLUMNS)}",
                          where=f"{path} line 1", fix="record the three end-effector coordinates")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(header):
            raise input_error(f"has {len(cells)} cells, the header {len(header)}",
                              where=f"{path} line {number}",
                              fix="write one value per column on every row")
        row = []
        for j, cell in enumerate(cells):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise input_error(f"{header[j]} is {cell.strip()!r}, not a finite number",
                                  where=f"{path} line {number} column {j + 1}",
                                  fix=f"write {header[j]} as a number (remove or repair the row)")
            if abs(v) > MAX_ABS_VALUE:
                raise input_error(f"{header[j]} is {cell.strip()}, beyond +-{MAX_ABS_VALUE:g} "
                                  "(no sensor or clock of a recording reads that; its square "
                                  "overflows the features)",
                                  where=f"{path} line {number} column {j + 1} ({header[j]})",
                                  fix=f"repair or remove the row; write {header[j]} in SI units")
            row.append(v)
        if rows and row[0] <= rows[-1][0]:
            raise input_error(f"t_s = {row[0]:g} s does not increase (previous {rows[-1][0]:g})",
                              where=f"{path} line {number} column 1",
                              fix="sort the rows by time and drop repeated samples")
        rows.append(row)
    if len(rows) < MIN_ROWS:
        raise input_error(f"holds {len(rows)} rows", where=str(path),
                          fix=f"record at least {MIN_ROWS} samples of a slide")
    data = np.asarray(rows)
    return Recording(path=path, t=data[:, 0],
                     columns={h: data[:, j] for j, h in enumerate(header) if j > 0})


def _positions_ok(header) -> bool:
    return sum(c in header for c in POSITION_COLUMNS) in (0, 3)


def _parse_fast(text: str, n_columns: int):
    """The rows of a well-formed recording (numpy's C parser), or None when anything is off
    (a cell, a count, a non-finite value, a time that does not increase, too few rows): the
    line-by-line reader then names the defect."""
    body = text[text.find("\n") + 1:]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            flat = np.fromstring(body.replace("\n", ","), sep=",")
    except (ValueError, DeprecationWarning):
        return None
    if flat.size % n_columns:
        return None
    data = flat.reshape(-1, n_columns)
    if body.count("\n") + (not body.endswith("\n")) != data.shape[0]:
        return None                                 # blank lines or a ragged row
    if (data.shape[0] < MIN_ROWS or data.shape[1] != n_columns or not np.isfinite(data).all()
            or np.abs(data).max() > MAX_ABS_VALUE or np.any(np.diff(data[:, 0]) <= 0)):
        return None
    return data


def recording_text(t, columns: Mapping[str, np.ndarray]) -> str:
    """The CSV text of a recording (``t_s`` then ``columns`` in order)."""
    t = np.asarray(t, float)
    names = list(columns)
    data = np.column_stack([t] + [np.asarray(columns[c], float).reshape(t.size) for c in names])
    buf = io.StringIO()
    buf.write(",".join([TIME_COLUMN, *names]) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    return buf.getvalue()


def write_recording(path: str | Path, t, columns: Mapping[str, np.ndarray]) -> Path:
    """Write a recording atomically (parent folders created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, recording_text(t, columns))
    return path


@dataclasses.dataclass(frozen=True)
class SetItem:
    """One recording of a labelled set: its path, label and group (the session folder's name,
    or the file itself when the label has no session folders)."""

    path: Path
    label: str
    group: str


def list_set(root: str | Path, *, where: str = "SET_DIR") -> list[SetItem]:
    """The recordings of a labelled set (module docstring), sorted. InputError when the folder
    is missing, has fewer than two labels, or a label holds no recording."""
    root = Path(root)
    if not root.is_dir():
        raise input_error(f"{str(root)!r} is not a directory", where=where,
                          fix="give a folder with one sub-folder of CSV recordings per label")
    items = []
    labels = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    for lab in labels:
        files = sorted(lab.glob("*.csv"))
        sessions = sorted(p for p in lab.iterdir() if p.is_dir() and not p.name.startswith("."))
        if files and sessions:
            raise input_error("holds both recordings and session folders", where=str(lab),
                              fix="put every recording of the label in a session folder, or "
                                  "none")
        for f in files:
            items.append(SetItem(f, lab.name, f"{lab.name}/{f.name}"))
        for s in sessions:
            for f in sorted(s.glob("*.csv")):
                items.append(SetItem(f, lab.name, s.name))
        if not files and not any(s.glob("*.csv") for s in sessions):
            raise input_error("holds no .csv recording", where=str(lab),
                              fix="record slides into it or remove the folder")
    if len({i.label for i in items}) < 2:
        raise input_error(f"has {len(labels)} label folder(s)", where=str(root),
                          fix="give one sub-folder per texture label, at least two labels")
    return items


def common_channels(recordings: Sequence[Recording]) -> list[str]:
    """The channels every recording has, in the first one's order."""
    first = recordings[0].channels
    return [c for c in first if all(c in r.columns for r in recordings[1:])]


__all__ = ["MIN_ROWS", "POSITION_COLUMNS", "Recording", "SetItem", "TIME_COLUMN",
           "common_channels", "list_set", "read_recording", "recording_text",
           "write_recording"]
