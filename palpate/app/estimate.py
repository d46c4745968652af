"""Estimate a surface from a contacts file and write it (frame W, metres): the library under
``palpate estimate`` and the surface ``palpate deploy`` writes at the end of a survey."""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from palpate.app.pad_calibration import apply_pad_calibration, read_pad_calibration
from palpate.app.mesh_std import mesh_std_support as per_vertex
from palpate.errors import InputError, input_error
from palpate.fileio import atomic_output_dir
from palpate.io.contacts import QUALITY_COLUMN, has_column, read_contacts
from palpate.mesh_io import obj_bytes, ply_bytes
from palpate.outputs import check_output_dir, check_written_by, output_lock
from palpate.systems.bezier import BezierSurface, fit_bezier_surface
from palpate.systems.contact_quality import QUALITIES
from palpate.systems.surface_estimator import estimate_from_arrays, parse_method


def estimate_file(*, contacts, out, method: str, mesh_samples: int = 9,
                  tool: str = "palpate estimate", pad_calibration=None) -> dict:
    """Read ``contacts`` (CSV), estimate with ``method``, write ``surface.obj``, ``patches.json``
    and ``summary.json`` into ``out`` atomically. Returns the summary. ``pad_calibration``: a
    file of ``palpate calibrate pad`` whose model moves the contacts to their touch points
    first (palpate.app.pad_calibration.apply_pad_calibration)."""
    check_output_dir(out)
    check_written_by(out, tool)  # `palpate estimate` never over a survey's own outputs
    with output_lock(out, tool=tool):
        return _estimate_file(contacts=contacts, out=out, method=method,
                              mesh_samples=mesh_samples, tool=tool,
                              pad_calibration=pad_calibration)


#: Most probes of a survey whose estimator is the GP (preflight, sweep): the survey's GP is the
#: exact, incremental one (measured, 2 shared cores: 100 contacts 3.9 s CPU, 400 15 s).
MAX_GP_CONTACTS = 500
#: Most contacts ``palpate estimate`` gives the GP: above the exact GP's 500 the fit is the local
#: experts' (systems/gp_local.py, linear in the contacts), up to their limit.
MAX_ESTIMATE_GP_CONTACTS = 10_000
#: Most contacts of one file (any method): the estimate of 100,000 contacts (thesis patches and
#: the per-vertex std of their mesh) had not finished after 7 minutes of CPU at 1.9 GB.
MAX_CONTACTS = 20_000
#: Most vertices of the written mesh (about 100 MB of OBJ text; beyond it a mistake).
MAX_MESH_VERTICES = 2_000_000


def _read_for(contacts, method: str):
    """The contacts for ``method``, and the GP's prior-mean plane: the thesis patches need
    survey lines; the GP takes scattered contacts too, with a median plane when they do not
    form lines (an adaptive survey's probes cluster on relief: docs/adaptive.md)."""
    if parse_method(method)[0] == "thesis":
        return read_contacts(contacts, quality=True), "mean"
    try:
        with warnings.catch_warnings(record=True) as seen:   # warn once, from the read kept
            warnings.simplefilter("always")
            result = read_contacts(contacts, quality=True)
    except InputError:
        return read_contacts(contacts, grid=False, quality=True), "median"
    for w in seen:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return result, "mean"


def _estimate_file(*, contacts, out, method, mesh_samples, tool, pad_calibration=None) -> dict:
    (p, n, lines, idx, _, recorded), plane = _read_for(contacts, method)
    family, guard, rule = parse_method(method)
    # Every limit is checked before any work (issue 37 item 3).
    if family == "gp" and len(p) > MAX_ESTIMATE_GP_CONTACTS:
        raise input_error(f"{len(p)} contacts, above the GP's limit of "
                          f"{MAX_ESTIMATE_GP_CONTACTS} (local experts above 500 contacts; "
                          "2,500 contacts take about a minute of CPU)",
                          where=f"{Path(contacts).name}",
                          fix="use --method thesis-highest, or estimate a part of the survey")
    if len(p) > MAX_CONTACTS:
        raise input_error(f"{len(p)} contacts, above the limit of {MAX_CONTACTS}",
                          where=f"{Path(contacts).name}",
                          fix=f"estimate a part of the survey (at most {MAX_CONTACTS} contacts, "
                              "e.g. a band of lines)")
    if mesh_samples < 2:
        raise input_error(f"--mesh-samples is {mesh_samples}", where="--mesh-samples",
                          fix="give 2 or more samples per patch side")
    cells = int(max(np.ptp(idx), np.ptp(lines), 1))
    vertices_planned = (cells * mesh_samples) ** 2  # an upper bound for both mesh kinds
    if vertices_planned > MAX_MESH_VERTICES:
        most = int(MAX_MESH_VERTICES ** 0.5 // cells)
        raise input_error(f"--mesh-samples {mesh_samples} makes a mesh of about "
                          f"{vertices_planned:.3g} vertices, above the limit of "
                          f"{MAX_MESH_VERTICES:,}", where="--mesh-samples",
                          fix=f"give at most {most} samples per patch side for this survey")
    quality, assumed = file_quality(recorded, has_column(contacts, QUALITY_COLUMN))
    if assumed:
        print(f"{tool}: {Path(contacts).name}: {assumed}", file=sys.stderr)
    cal = None
    if pad_calibration is not None:
        cal = read_pad_calibration(pad_calibration)
        p = apply_pad_calibration(p, n, cal)
    t0 = time.perf_counter()
    # The one GP fit of the estimate: the quality comes from the file, and the std of
    # surface.ply is the honest std of this same fit (mesh_std_support reuses it).
    estimate = estimate_from_arrays(p, n, lines, idx, method=method, plane=plane,
                                    quality=None if np.all(quality == "ok") else quality)
    fit_s = time.perf_counter() - t0
    patches = estimate if isinstance(estimate, BezierSurface) else fit_bezier_surface(
        p, n, lines, idx, middle="highest", guard=True)
    if len(patches) == 0 and isinstance(estimate, BezierSurface):
        raise input_error("no patch can be formed: no two neighbouring lines share two "
                          "neighbouring probe indices", where=f"{Path(contacts).name}",
                          fix="record lines whose probes have matching indices")
    if isinstance(estimate, BezierSurface):
        vertices, triangles = estimate.mesh(mesh_samples)
    else:
        side = max(2, (mesh_samples - 1) * int(max(np.ptp(idx), np.ptp(lines))) + 1)
        vertices, triangles = estimate.mesh(side)
    summary = {
        "method": method,
        "contacts": int(len(p)),
        "lines": int(len(set(lines.tolist()))),
        "frame": "W (base_link), metres",
        "fit_ms": 1e3 * fit_s,
        "mesh": {"vertices": int(len(vertices)), "triangles": int(len(triangles))},
        "region_xy_m": [float(v) for v in (*p[:, :2].min(0), *p[:, :2].max(0))],
        "surface_z_range_m": [float(vertices[:, 2].min()), float(vertices[:, 2].max())],
        "patches": int(len(patches)),
        "skipped_patches": [vars(s) for s in patches.skipped],
        "control_point_rules": patches.rule_counts,
        "pad_calibration": None if cal is None else dict(vars(cal), file=str(pad_calibration)),
        "quality": {k: int(np.sum(quality == k)) for k in QUALITIES},
        "quality_assumed": assumed or None,
    }
    if family == "gp":
        summary["gp"] = estimate.to_json()
        summary["conservative"] = (
            f"height_upper = mean + {estimate.conservative_k:g} sqrt(std^2 + "
            f"({estimate.conservative_noise_fraction:g} sigma_p)^2) (docs/surface.md)")
    else:
        summary["conservative"] = (f"height_upper = height + {estimate.conservative_offset_m:g} "
                                   "m (docs/surface.md)")
    comment = f"{tool}, method {method}, frame W, metres"
    with atomic_output_dir(out, command=tool) as tmp:
        (tmp / "surface.obj").write_bytes(obj_bytes(vertices, triangles, comment=comment))
        std, support = mesh_std_support(estimate, vertices, p, quality, None, n_W=n)
        (tmp / "surface.ply").write_bytes(ply_bytes(
            vertices, triangles, comment=comment + "; std_m: 1-sigma height error [m], "
            "support: 1 measured, 0 not (docs/surface.md)",
            properties={"std_m": std, "support": support}))
        (tmp / "patches.json").write_text(json.dumps(patches.to_json(), indent=1) + "\n")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


#: What ``palpate estimate`` assumes of a file without a quality column.
ASSUMED_WITHOUT_QUALITY = (
    "no quality column: every contact taken as a point and its normal (ok); no limit of this "
    "pad (its tilt stop, its press) applied to contacts from elsewhere")


def file_quality(recorded, has_quality: bool) -> tuple[np.ndarray, str]:
    """The quality of a file's contacts and what was assumed (issue 32 item 4): the file's own
    ``quality`` column when it has one (the survey that recorded them classified them with what
    its hardware measured: the press, the tilt, the misses), else every contact ``ok`` and the
    sentence :data:`ASSUMED_WITHOUT_QUALITY` (the file shows points and normals only; a tilt
    limit or a press threshold of this pad says nothing about contacts of another device)."""
    recorded = np.asarray(recorded, dtype=str).reshape(-1)
    if has_quality:
        return recorded, ""
    return np.full(len(recorded), "ok"), ASSUMED_WITHOUT_QUALITY


def mesh_std_support(estimate, vertices, p_W, quality, drops, *, n_W=None):
    """Per-vertex (std_m, support) of the estimate's mesh (palpate.app.survey)."""
    return per_vertex(estimate, vertices, p_W, quality, drops, n_W=n_W)
