"""What each ``palpate texture`` action does, from the parsed options (palpate.commands.texture
only parses, calls one of these and prints the lines returned).

Every option is checked here before anything runs (an InputError names it and says how to fix
it): :func:`record`, :func:`train`, :func:`classify`, :func:`evaluate`, :func:`generate`,
:func:`plates`; the simulated slide is palpate.app.texture.slide.run_simulated. ``opts`` is the
argparse namespace (attribute names = the options' long names).
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

from palpate.app.plates import write_plates
from palpate.app.progress import ProgressBar
from palpate.app.texture.generator import (SensorSpec, TrialSpec, VibrationChannel,
                                           write_generated_set)
from palpate.app.texture.learning import classify_files, evaluate_set, train_model
from palpate.app.texture.model import save_model
from palpate.app.texture.record import RecordOptions, record_slides
from palpate.errors import input_error
from palpate.fileio import atomic_write_text
from palpate.outputs import check_output_file, claim_output_dir
from palpate.systems.texture import TEXTURE_NAMES


def _band(opts):
    band = None
    if opts.band is not None:
        try:
            lo, hi = (float(v) for v in str(opts.band).split(":"))
        except ValueError:
            lo = hi = math.nan
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise input_error(f"{opts.band!r}", where="--band",
                              fix="give KMIN:KMAX in 1/m with 0 < KMIN < KMAX, e.g. 400:39000")
        band = (lo, hi)
    if opts.bands is not None and not 2 <= opts.bands <= 64:
        raise input_error(f"{opts.bands}", where="--bands", fix="give 2 to 64 bands")
    return band, opts.bands


def _l2(value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise input_error(f"{value}", where="--l2", fix="give a positive penalty, e.g. 0.01")
    return value


def _channels(text):
    if text is None:
        return None
    out = [c.strip() for c in text.split(",") if c.strip()]
    if not out:
        raise input_error(f"{text!r} names no channel", where="--channels",
                          fix="give comma-separated names, e.g. pressure_kPa,az_S_mps2")
    return out


def _speed_m_s(value) -> float:
    if value is None:
        return 0.0
    if not (math.isfinite(value) and value > 0):
        raise input_error(f"{value}", where="--speed", fix="give the slides' speed in mm/s, > 0")
    return value * 1e-3


def _threshold(value):
    if value is not None and not 0.0 <= value <= 1.0:
        raise input_error(f"{value}", where="--threshold", fix="give a probability in [0, 1]")
    return value


def _chosen(ch: dict) -> str:
    return ("the baseline (Welch Hz bands + nearest centroid)" if ch["kind"] != "logistic" else
            f"spatial bands to {ch['band_fraction']:g} x Nyquist, levels "
            f"{'on' if ch['absolute_levels'] else 'off'}, L2 {ch['l2']:g}")


def record(opts) -> list[str]:
    """Slide over a deploy survey on the real arm; one recording per slide."""
    # Before the arm moves: writable, not the survey read, not another command's directory.
    claim_output_dir(opts.out, command="palpate texture record",
                     inputs=[opts.survey, opts.scenario])
    files = record_slides(RecordOptions(
        survey=Path(opts.survey), arm_port=opts.arm_port, sensor_port=opts.sensor_port,
        label=opts.label, out=Path(opts.out), repeats=opts.repeats, session=opts.session,
        speed_mm_s=opts.speed, depth_mm=opts.depth, y_m=opts.y, scenario=opts.scenario,
        real_time_rate=opts.real_time_rate, dry_run=opts.dry_run))
    return [f"-> {len(files)} recording(s) in {files[0].parent}/"] if files else []


def train(opts) -> list[str]:
    """Train on ``opts.set_dir`` and write ``opts.out`` (MODEL.json)."""
    threshold = _threshold(opts.threshold)
    band, bands = _band(opts)
    # Before training: never over a recording of the set (or the set itself), never a folder.
    check_output_file(opts.out, inputs=[opts.set_dir], suffix=".json")
    model = train_model(opts.set_dir, channels=_channels(opts.channels), l2=_l2(opts.l2),
                        threshold=threshold, speed_m_s=_speed_m_s(opts.speed), band=band,
                        n_bands=bands, progress=ProgressBar())
    save_model(model, opts.out)
    counts = ", ".join(f"{k} {v}" for k, v in model["counts"].items())
    sel, unk = model["selection"], model["unknown"]
    ch = sel["chosen"]
    rej = unk["held_out_texture_rejected"]
    lim, thr = unk["novelty_limit"], unk["threshold"]
    far = " or ".join(([] if lim is None else [f"novelty beyond {lim:.2f}"])
                      + ([f"confidence below {thr:.3f}"] if thr > 0 else [])) or "never"
    return [f"trained on {sum(model['counts'].values())} recordings ({counts}); channels "
            f"{', '.join(model['channels'])} at {model['rates_hz']['min']:g}-"
            f"{model['rates_hz']['max']:g} Hz; speed {model['speed_m_s']['min'] * 1e3:.1f}-"
            f"{model['speed_m_s']['max'] * 1e3:.1f} mm/s",
            f"chosen by {sel['folds']}-fold cross-validation: {_chosen(ch)}: accuracy "
            f"{ch['cv_accuracy']:.3f} (baseline {sel['baseline_cv_accuracy']:.3f})",
            f"unknown at {far} (distance to the nearest known texture): known recordings "
            f"called unknown {unk['cv_known_unknown']:.3f} (cross-validated)"
            + ("" if rej is None else f", a texture left out of training rejected {rej:.3f}")
            + f" -> {opts.out}"]


def classify(opts) -> list[str]:
    """A label, its confidence and its novelty per recording."""
    threshold = _threshold(opts.threshold)
    if opts.novelty is not None and not (math.isfinite(opts.novelty) and opts.novelty > 0):
        raise input_error(f"{opts.novelty}", where="--novelty",
                          fix="give a distance > 0 (the model's own limit is its "
                              "unknown.novelty_limit)")
    novelty = math.inf if opts.no_novelty else opts.novelty
    lines = []
    for r in classify_files(opts.model, opts.files, threshold=threshold, novelty=novelty,
                            progress=ProgressBar()):
        far = "" if r["novelty"] is None else f"; novelty {r['novelty']:.1f}"
        warn = (f"; slid too fast for the model's band of {', '.join(r['beyond_nyquist'])} "
                "(beyond this recording's Nyquist)" if r["beyond_nyquist"] else "")
        lines.append(f"{r['file']}: {r['label']} (confidence {r['confidence']:.3f}; best "
                     f"{r['best']}{far}{warn})")
    return lines


def evaluate(opts) -> list[str]:
    """Held-out accuracy of the selected model and of the baseline on the same folds; writes
    ``opts.out``/evaluate.json and confusion.png."""
    out = claim_output_dir(opts.out, command="palpate texture evaluate", inputs=[opts.set_dir])
    band, bands = _band(opts)
    res = evaluate_set(opts.set_dir, channels=_channels(opts.channels), l2=_l2(opts.l2),
                       png=out / "confusion.png", speed_m_s=_speed_m_s(opts.speed), band=band,
                       n_bands=bands, progress=ProgressBar())
    atomic_write_text(out / "evaluate.json", json.dumps(res, indent=1) + "\n")
    ch = res["selection"]["chosen"]
    lines = [f"held out by {res['grouping']}: {res['folds']} folds, {res['recordings']} "
             f"recordings, labels {', '.join(res['labels'])}",
             "model chosen by cross-validation: " + ("the baseline itself" if ch["kind"] !=
                                                     "logistic" else _chosen(ch))]
    for key, name in (("ours", "learnt (selected)"),
                      ("baseline", "Welch Hz band powers + nearest centroid")):
        r = res[key]
        recall = ", ".join(f"{k} {v:.2f}" for k, v in r["recall"].items())
        lines.append(f"{name}: accuracy {r['accuracy']:.3f} (recall {recall})")
    return lines + [f"-> {out}/evaluate.json, {out}/confusion.png"]


def generate(opts) -> list[str]:
    """A generated labelled set (palpate.app.texture.generator) in ``opts.out``."""
    if not (math.isfinite(opts.rate) and 200.0 <= opts.rate <= 3000.0):
        raise input_error(f"{opts.rate}", where="--rate", fix="give 200 to 3000 Hz")
    if not 1 <= opts.trials <= 1000:
        raise input_error(f"{opts.trials}", where="--trials", fix="give 1 to 1000")
    if not 0 <= opts.seed < 2**63:
        raise input_error(f"--seed is {opts.seed}", where="--seed",
                          fix=f"give a whole number from 0 to {2**63 - 1} (numpy's seeds are not "
                              "negative)")
    try:
        lo, hi = (float(v) for v in str(opts.speed).split(":"))
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 5.0 <= lo <= hi <= 100.0):
        raise input_error(f"{opts.speed!r}", where="--speed",
                          fix="give LO:HI in mm/s with 5 <= LO <= HI <= 100, e.g. 20:50")
    channels = (VibrationChannel(),) if opts.vibration_channels == 1 else (
        VibrationChannel("vibration_1_V"),
        VibrationChannel("vibration_2_V", f_n_hz=900.0, zeta=0.5, gain=0.01))
    claim_output_dir(opts.out, command="palpate texture generate")  # never into a survey's
    with _removed_on_failure(Path(opts.out)):  # a full disk leaves no label folder behind
        files = write_generated_set(opts.out, trials=opts.trials, seed=opts.seed,
                                    sensor=SensorSpec(rate_hz=opts.rate, vibration=channels),
                                    trial=TrialSpec(speed_m_s=(lo * 1e-3, hi * 1e-3)))
    return [f"-> {len(files)} recordings in {opts.out}/ (10 textures, {opts.rate:g} Hz)"]


@contextlib.contextmanager
def _removed_on_failure(out: Path):
    """On any exception (a full disk, a signal) remove what this block added below ``out`` (the
    files and folders that were not there before) and the folders made for it: a generated set
    is reproduced whole from its seed, so a partial one is only litter."""
    made = []
    probe = out
    while not probe.exists() and probe != probe.parent:
        made.append(probe)
        probe = probe.parent
    before = set(out.rglob("*")) if out.is_dir() else set()
    try:
        yield
    except BaseException:
        added = sorted(set(out.rglob("*")) - before if out.is_dir() else (),
                       key=lambda p: len(p.parts), reverse=True)
        for p in added:
            with contextlib.suppress(OSError):
                p.rmdir() if p.is_dir() and not p.is_symlink() else p.unlink()
        for folder in made:
            try:
                folder.rmdir()
            except OSError:
                break
        raise


def plates(opts) -> list[str]:
    """Printable STL plates of textures A-D (palpate.app.plates)."""
    name = str(opts.texture).strip().upper()
    names = list(TEXTURE_NAMES) if name == "ALL" else [n.strip() for n in name.split(",")]
    claim_output_dir(opts.out, command="palpate texture plates")
    files = write_plates(opts.out, names=names, surface=opts.surface)
    return ["-> " + ", ".join(str(f) for f in files) + f", {opts.out}/plates.json"]


__all__ = ["classify", "evaluate", "generate", "plates", "record", "train"]
