"""``palpate texture``: slide the pad over a surveyed surface and name its texture (thesis 5.3).

    palpate texture --survey DIR [--texture A|B|C|D|all] [--speed MM_S] [--seed N] [--out DIR]
                    [--scenario FILE] [--y Y_M] [--depth MM]
    palpate texture record --arm-port P --sensor-port P --survey DIR --label NAME [--repeats N]
    palpate texture train SET_DIR --out MODEL.json [--channels A,B,...] [--band KMIN:KMAX]
    palpate texture classify MODEL.json RECORDING.csv...
    palpate texture evaluate SET_DIR [--out DIR] [--band KMIN:KMAX] [--bands N]
    palpate texture generate --out SET_DIR [--rate HZ] [--trials N] [--seed N]
    palpate texture plates --out DIR

The actions are thin: palpate.texture_record (record), palpate.texture_learning (train,
classify, evaluate), palpate.plates (plates); recordings are palpate.recordings' CSV format.
Without an action (the simulated slide):

Reads the survey's ``DIR/contacts.csv`` (and ``DIR/report/metrics.json`` for the surface's name
and region when present), refits the surface with the estimator and plans a slide down the
surface over its *conservative* estimate (palpate.systems.slide_plan), then runs it in
simulation on the station with ``--texture`` printed on the surface (palpate.diagrams.texture;
``all``: the four textures one after the other, with comparison figures). The classifier is a
nearest centroid on spatial-frequency features, fitted on synthetic slides (the pure excitation
core, noise seeds 1000-1002, at the run's speed) before the run. Writes, all at once into OUT:

- ``streams/<T>/imu.csv``, ``barometer.csv``, ``arm.csv``, ``truth.csv`` (see
  ``streams/README.md``);
- ``recordings/<T>/sim_s<seed>.csv``: the slide as a recording (palpate.recordings), so a
  simulated set trains like a recorded one;
- ``spectra/<T>.csv``: per stream, frequency [Hz], spatial frequency [1/m] and Welch PSD;
- ``report/texture.json``: the plan, the safety outcome, dominant frequencies, spatial
  frequencies, band energies and the predicted texture with its centroid distances;
- ``report/<T>_spectra.png`` (each stream over the slide and its spectrum against spatial
  frequency), and with ``all`` ``report/compare_<sensor>.png`` like thesis figures 5.122-5.129.

On the real arm the same slide diagram runs over ``make_station(hardware=True)`` (the real
texture vibrates the real sensors); this command drives the simulation only (docs/texture.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from palpate.errors import input_error

DEFAULT_OUT = "out/texture"
TOOL = "palpate texture"
from palpate.texture_record import PAD_MARGIN_M, SPEED_RANGE_MM_S  # noqa: E402,F401


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "texture", help="slide over a surveyed surface (simulated texture) and classify it",
        description=__doc__.splitlines()[0])
    p.add_argument("--survey", default=None,
                   help="output directory of palpate simulate (contacts.csv, report/metrics.json)")
    p.add_argument("--texture", default="C",
                   help="texture printed on the simulated surface: A, B, C, D or all "
                        "(default %(default)s)")
    p.add_argument("--speed", type=float, default=10.0,
                   help="sliding speed along the surface [mm/s] (default %(default)s)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the sensor noise and texture roughness (default: scenario's)")
    p.add_argument("--out", default=DEFAULT_OUT, help="output directory (default %(default)s)")
    p.add_argument("--scenario", default=None, help="scenario YAML (default: built-in defaults)")
    p.add_argument("--y", type=float, default=None,
                   help="y of the slide line in the base frame [m] (default: the survey's middle)")
    p.add_argument("--depth", type=float, default=0.5,
                   help="face target below the conservative estimate [mm] (default %(default)s)")
    p.set_defaults(func=run)
    # Optional: without an action, texture slides over a simulated survey (--survey DIR).
    actions = p.add_subparsers(dest="texture_action", metavar="[ACTION]", required=False,
                               title="actions (optional; without one: slide over a "
                                     "simulated survey)")

    r = actions.add_parser("record", help="slide over a deploy survey on the real arm and "
                                          "record the streams (every safety of deploy)",
                           description="Slide over the estimated surface of a deploy survey on "
                                       "the real arm; write one recording per slide.")
    r.add_argument("--arm-port", required=True, metavar="PORT",
                   help="serial device of the Dynamixel bus (U2D2)")
    r.add_argument("--sensor-port", required=True, metavar="PORT",
                   help="serial device of the tactile module's stream")
    r.add_argument("--survey", required=True, metavar="DIR",
                   help="output directory of palpate deploy (contacts.csv, scenario.yaml)")
    r.add_argument("--label", required=True, help="texture label: the recordings' folder name")
    r.add_argument("--repeats", type=int, default=1, help="slides to record (default 1)")
    r.add_argument("--session", default=None,
                   help="session folder under the label (evaluation holds sessions out)")
    r.add_argument("--out", default="out/recordings", metavar="SET_DIR",
                   help="labelled set to add to (default %(default)s)")
    r.add_argument("--speed", type=float, default=10.0, help="speed along the surface [mm/s]")
    r.add_argument("--depth", type=float, default=0.5,
                   help="face target below the conservative estimate [mm] (default 0.5)")
    r.add_argument("--y", type=float, default=None, help="y of the slide line [m]")
    r.add_argument("--scenario", default=None,
                   help="scenario YAML (default: the survey's own scenario.yaml)")
    r.add_argument("--real-time-rate", type=float, default=1.0, metavar="R",
                   help="pace at R x the wall clock (1 on the real arm; below 1 only for "
                        "hardware in the loop on a slow machine)")
    r.add_argument("--dry-run", action="store_true",
                   help="preflight and plan only; do not move the arm")
    r.set_defaults(func=run_record)

    t = actions.add_parser("train", help="train a texture classifier on a labelled set",
                           description="Train on SET_DIR (one sub-folder of recordings per "
                                       "label); write MODEL.json.")
    t.add_argument("set_dir", metavar="SET_DIR")
    t.add_argument("--out", required=True, metavar="MODEL.json")
    t.add_argument("--channels", default=None,
                   help="comma-separated channel names (default: every channel of every file)")
    t.add_argument("--l2", type=float, default=None,
                   help="L2 penalty (default: cross-validated over 0.001-1)")
    t.add_argument("--speed", type=float, default=None, metavar="MM_S",
                   help="slide speed of recordings without x_E_m,y_E_m,z_E_m [mm/s]")
    t.add_argument("--threshold", type=float, default=None,
                   help="confidence below which classify says unknown (default: calibrated "
                        "on the set's cross-validation)")
    _band_options(t)
    t.set_defaults(func=run_train)

    c = actions.add_parser("classify", help="label recordings with a trained model",
                           description="A label and a confidence per recording.")
    c.add_argument("model", metavar="MODEL.json")
    c.add_argument("files", nargs="+", metavar="RECORDING.csv")
    c.add_argument("--threshold", type=float, default=None,
                   help="confidence below which the label is unknown (default: the model's)")
    c.add_argument("--novelty", type=float, default=None, metavar="RADII",
                   help="unknown when farther than RADII class radii from the predicted "
                        "class's training recordings (Mahalanobis; default: the model's "
                        "calibrated limit)")
    c.set_defaults(func=run_classify)
    c.add_argument("--no-novelty", action="store_true",
                   help="label by confidence alone (ignore the model's calibrated novelty limit)")

    e = actions.add_parser("evaluate", help="held-out accuracy on a labelled set, vs the "
                                            "Welch + nearest-centroid baseline",
                           description="Leave one recording (or session) out; accuracy, "
                                       "per-class recall, confusion-matrix PNG.")
    e.add_argument("set_dir", metavar="SET_DIR")
    e.add_argument("--channels", default=None, help="comma-separated channel names")
    e.add_argument("--speed", type=float, default=None, metavar="MM_S",
                   help="slide speed of recordings without x_E_m,y_E_m,z_E_m [mm/s]")
    e.add_argument("--out", default="out/texture_eval", metavar="DIR",
                   help="where evaluate.json and confusion.png go (default %(default)s)")
    e.add_argument("--l2", type=float, default=None,
                   help="L2 penalty (default: cross-validated over 0.001-1)")
    _band_options(e)
    e.set_defaults(func=run_evaluate)

    g = actions.add_parser("generate", help="write a labelled set of recordings with the "
                                             "statistics of a real tactile sensor (tests, "
                                             "benchmarks)",
                           description="Ten textures (gratings, roughness, mixtures) slid at "
                                       "20-50 mm/s by a sensor with high-rate vibration, "
                                       "pressure and positions at lower rates "
                                       "(palpate.texture_generator).")
    g.add_argument("--out", required=True, metavar="SET_DIR")
    g.add_argument("--rate", type=float, default=2200.0, metavar="HZ",
                   help="vibration (row) rate [Hz], 200-3000 (default %(default)s)")
    g.add_argument("--trials", type=int, default=10, help="recordings per texture (default 10)")
    g.add_argument("--seed", type=int, default=0, help="seed of every draw (default 0)")
    g.add_argument("--speed", default="23:27", metavar="LO:HI",
                   help="range of the trials' sliding speeds [mm/s] (default %(default)s)")
    g.add_argument("--vibration-channels", type=int, default=1, choices=(1, 2),
                   help="vibration sensors (2: a second one with another resonance)")
    g.set_defaults(func=run_generate)

    pl = actions.add_parser("plates", help="printable STL plates of textures A-D",
                            description="STL plates of the thesis's textures (figure 5.120).")
    pl.add_argument("--out", required=True, metavar="DIR")
    pl.add_argument("--texture", default="all", help="A, B, C, D or all (default all)")
    pl.add_argument("--surface", default=None,
                    help="print the textures on this named truth surface (thesis: curved_ramp) "
                         "instead of flat plates")
    pl.set_defaults(func=run_plates)


def _band_options(p) -> None:
    p.add_argument("--band", default=None, metavar="KMIN:KMAX",
                   help="spatial band of the features [1/m], e.g. 400:39000 (default: from "
                        "each channel's rate and the slides' speed, up to its Nyquist; the "
                        "upper limit is still kept below each channel's Nyquist)")
    p.add_argument("--bands", type=int, default=None, metavar="N",
                   help="log-spaced feature bands in the band (default 16)")


class _Progress:
    """A progress bar on stderr: redrawn in place on a terminal, plain lines (every 10 %)
    otherwise."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.last = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        pct = int(100 * done / max(total, 1))
        if self.tty:
            bar = "#" * (pct // 4)
            end = "\n" if done >= total else ""
            self.stream.write(f"\r{stage:>16} [{bar:<25}] {done}/{total}{end}")
            self.stream.flush()
        elif (stage, pct // 10) != self.last and (pct % 10 == 0 or done >= total
                                                  or self.last is None
                                                  or self.last[0] != stage):
            self.last = (stage, pct // 10)
            self.stream.write(f"{stage}: {done}/{total} ({pct} %)\n")
            self.stream.flush()


def _band(args):
    band = None
    if args.band is not None:
        try:
            lo, hi = (float(v) for v in str(args.band).split(":"))
        except ValueError:
            lo = hi = math.nan
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise input_error(f"{args.band!r}", where="--band",
                              fix="give KMIN:KMAX in 1/m with 0 < KMIN < KMAX, e.g. 400:39000")
        band = (lo, hi)
    if args.bands is not None and not 2 <= args.bands <= 64:
        raise input_error(f"{args.bands}", where="--bands", fix="give 2 to 64 bands")
    return band, args.bands


def _l2(value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise input_error(f"{value}", where="--l2", fix="give a positive penalty, e.g. 0.01")
    return value


# ---- the actions (thin: parse, call the library, print) ------------------------------------------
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


def run_record(args) -> int:
    from palpate.fileio import claim_output_dir
    from palpate.texture_record import RecordOptions, record_slides

    # Before the arm moves: writable, not the survey read, not another command's directory.
    claim_output_dir(args.out, command="palpate texture record",
                     inputs=[args.survey, args.scenario])
    files = record_slides(RecordOptions(
        survey=Path(args.survey), arm_port=args.arm_port, sensor_port=args.sensor_port,
        label=args.label, out=Path(args.out), repeats=args.repeats, session=args.session,
        speed_mm_s=args.speed, depth_mm=args.depth, y_m=args.y, scenario=args.scenario,
        real_time_rate=args.real_time_rate, dry_run=args.dry_run))
    if files:
        print(f"-> {len(files)} recording(s) in {files[0].parent}/")
    return 0


def run_train(args) -> int:
    from palpate.texture_learning import save_model, train_model

    if args.threshold is not None and not 0.0 <= args.threshold <= 1.0:
        raise input_error(f"{args.threshold}", where="--threshold",
                          fix="give a probability in [0, 1]")
    band, bands = _band(args)
    from palpate.fileio import check_output_file

    # Before training: never over a recording of the set (or the set itself), never a folder.
    check_output_file(args.out, inputs=[args.set_dir], suffix=".json")
    model = train_model(args.set_dir, channels=_channels(args.channels), l2=_l2(args.l2),
                        threshold=args.threshold, speed_m_s=_speed_m_s(args.speed), band=band,
                        n_bands=bands, progress=_Progress())
    save_model(model, args.out)
    counts = ", ".join(f"{k} {v}" for k, v in model["counts"].items())
    sel, unk = model["selection"], model["unknown"]
    ch = sel["chosen"]
    what = ("the baseline (Welch Hz bands + nearest centroid)" if ch["kind"] != "logistic" else
            f"spatial bands to {ch['band_fraction']:g} x Nyquist, levels "
            f"{'on' if ch['absolute_levels'] else 'off'}, L2 {ch['l2']:g}")
    print(f"trained on {sum(model['counts'].values())} recordings ({counts}); channels "
          f"{', '.join(model['channels'])} at {model['rates_hz']['min']:g}-"
          f"{model['rates_hz']['max']:g} Hz; speed "
          f"{model['speed_m_s']['min'] * 1e3:.1f}-{model['speed_m_s']['max'] * 1e3:.1f} mm/s")
    print(f"chosen by {sel['folds']}-fold cross-validation: {what}: accuracy "
          f"{ch['cv_accuracy']:.3f} (baseline {sel['baseline_cv_accuracy']:.3f})")
    rej = unk["held_out_texture_rejected"]
    far = ("" if unk["novelty_radii"] is None
           else f" or beyond {unk['novelty_radii']:.2f} class radii")
    print(f"unknown below confidence {unk['threshold']:.3f}{far}: known recordings called unknown "
          f"{unk['cv_known_unknown']:.3f} (cross-validated)"
          + ("" if rej is None else f", a texture left out of training rejected {rej:.3f}")
          + f" -> {args.out}")
    return 0


def run_classify(args) -> int:
    from palpate.texture_learning import classify_files

    if args.threshold is not None and not 0.0 <= args.threshold <= 1.0:
        raise input_error(f"{args.threshold}", where="--threshold",
                          fix="give a probability in [0, 1]")
    if args.novelty is not None and not (math.isfinite(args.novelty) and args.novelty > 0):
        raise input_error(f"{args.novelty}", where="--novelty",
                          fix="give a distance in class radii, > 0 (e.g. 7)")
    novelty = math.inf if args.no_novelty else args.novelty
    for r in classify_files(args.model, args.files, threshold=args.threshold,
                            novelty=novelty, progress=_Progress()):
        novelty = "" if r["novelty"] is None else f"; {r['novelty']:.1f} class radii away"
        warn = (f"; slid too fast for the model's band of {', '.join(r['beyond_nyquist'])} "
                "(beyond this recording's Nyquist)" if r["beyond_nyquist"] else "")
        print(f"{r['file']}: {r['label']} (confidence {r['confidence']:.3f}; best "
              f"{r['best']}{novelty}{warn})")
    return 0


def run_evaluate(args) -> int:
    from palpate.fileio import atomic_write_text, claim_output_dir
    from palpate.texture_learning import evaluate_set

    out = claim_output_dir(args.out, command="palpate texture evaluate", inputs=[args.set_dir])
    band, bands = _band(args)
    res = evaluate_set(args.set_dir, channels=_channels(args.channels), l2=_l2(args.l2),
                       png=out / "confusion.png", speed_m_s=_speed_m_s(args.speed), band=band,
                       n_bands=bands, progress=_Progress())
    atomic_write_text(out / "evaluate.json", json.dumps(res, indent=1) + "\n")
    print(f"held out by {res['grouping']}: {res['folds']} folds, {res['recordings']} recordings, "
          f"labels {', '.join(res['labels'])}")
    ch = res["selection"]["chosen"]
    print("model chosen by cross-validation: " + (
        "the baseline itself" if ch["kind"] != "logistic" else
        f"spatial bands to {ch['band_fraction']:g} x Nyquist, levels "
        f"{'on' if ch['absolute_levels'] else 'off'}, L2 {ch['l2']:g}"))
    for key, name in (("ours", "learnt (selected)"),
                      ("baseline", "Welch Hz band powers + nearest centroid")):
        r = res[key]
        recall = ", ".join(f"{k} {v:.2f}" for k, v in r["recall"].items())
        print(f"{name}: accuracy {r['accuracy']:.3f} (recall {recall})")
    print(f"-> {out}/evaluate.json, {out}/confusion.png")
    return 0


def run_generate(args) -> int:
    from palpate.fileio import check_output_dir
    from palpate.texture_generator import SensorSpec, TrialSpec, VibrationChannel, \
        write_generated_set

    if not (math.isfinite(args.rate) and 200.0 <= args.rate <= 3000.0):
        raise input_error(f"{args.rate}", where="--rate", fix="give 200 to 3000 Hz")
    if not 1 <= args.trials <= 1000:
        raise input_error(f"{args.trials}", where="--trials", fix="give 1 to 1000")
    try:
        lo, hi = (float(v) for v in str(args.speed).split(":"))
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 5.0 <= lo <= hi <= 100.0):
        raise input_error(f"{args.speed!r}", where="--speed",
                          fix="give LO:HI in mm/s with 5 <= LO <= HI <= 100, e.g. 20:50")
    channels = (VibrationChannel(),) if args.vibration_channels == 1 else (
        VibrationChannel("vibration_1_V"),
        VibrationChannel("vibration_2_V", f_n_hz=900.0, zeta=0.5, gain=0.01))
    check_output_dir(args.out)
    files = write_generated_set(args.out, trials=args.trials, seed=args.seed,
                                sensor=SensorSpec(rate_hz=args.rate, vibration=channels),
                                trial=TrialSpec(speed_m_s=(lo * 1e-3, hi * 1e-3)))
    print(f"-> {len(files)} recordings in {args.out}/ (10 textures, {args.rate:g} Hz)")
    return 0


def run_plates(args) -> int:
    from palpate.fileio import claim_output_dir
    from palpate.plates import write_plates
    from palpate.systems.texture import TEXTURE_NAMES

    name = str(args.texture).strip().upper()
    names = list(TEXTURE_NAMES) if name == "ALL" else [n.strip() for n in name.split(",")]
    claim_output_dir(args.out, command="palpate texture plates")
    files = write_plates(args.out, names=names, surface=args.surface)
    print("-> " + ", ".join(str(f) for f in files) + f", {args.out}/plates.json")
    return 0


# ---- inputs --------------------------------------------------------------------------------------
def check_args(args: argparse.Namespace) -> list[str]:
    """Check the options (raises InputError naming the option); returns the textures to run."""
    from palpate.systems.texture import TEXTURE_NAMES

    name = str(args.texture).strip().upper()
    textures = list(TEXTURE_NAMES) if name == "ALL" else [name]
    if textures[0] not in TEXTURE_NAMES:
        raise input_error(f"no texture named {args.texture!r}", where="--texture",
                          fix="choose one of " + ", ".join(TEXTURE_NAMES) + " or all")
    lo, hi = SPEED_RANGE_MM_S
    if not (math.isfinite(args.speed) and lo <= args.speed <= hi):
        raise input_error(f"{args.speed} mm/s is outside {lo:g}-{hi:g} mm/s", where="--speed",
                          fix=f"slide at {lo:g} to {hi:g} mm/s (the 50 Hz barometer resolves the "
                              "finest grating up to 20 mm/s)")
    if args.seed is not None and args.seed < 0:
        raise input_error(f"{args.seed} is negative", where="--seed", fix="give a seed >= 0")
    if not (math.isfinite(args.depth) and 0.0 <= args.depth < 3.0):
        raise input_error(f"{args.depth} mm", where="--depth",
                          fix="press 0 to 3 mm below the estimate (light contact)")
    if args.survey is None:
        raise input_error("no survey given", where="--survey",
                          fix="give the output directory of palpate simulate (or use an action: "
                              "record, train, classify, evaluate, plates)")
    survey = Path(args.survey)
    if not survey.is_dir():
        raise input_error(f"{str(survey)!r} is not a directory", where="--survey",
                          fix="give the output directory of palpate simulate")
    if not (survey / "contacts.csv").is_file():
        raise input_error(f"{str(survey)!r} has no contacts.csv", where="--survey",
                          fix="run palpate simulate --out DIR first, or point at its output")
    return textures


def load_survey(args: argparse.Namespace):
    """(scenario, estimate, contacts arrays, region) from the survey directory and options."""
    from palpate.contacts_io import read_contacts
    from palpate.diagrams.scenario import load_scenario
    from palpate.diagrams.scenario_check import validate
    from palpate.models.surfaces import SURFACES
    from palpate.systems.surface_estimator import estimate_from_arrays

    survey = Path(args.survey)
    p, n, lines, idx, _ = read_contacts(survey / "contacts.csv")
    scenario = load_scenario(args.scenario)
    metrics_path = survey / "report" / "metrics.json"
    region = (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()),
              float(p[:, 1].max()))
    if metrics_path.is_file():
        try:
            metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError
            raise input_error(f"cannot be read as JSON ({e})", where=str(metrics_path),
                              fix="rerun the survey or delete the broken file") from None
        name = metrics.get("surface_name") if isinstance(metrics, dict) else None
        if name not in SURFACES:
            raise input_error(f"surface {name!r} has no analytic truth to print a texture on",
                              where=f"{metrics_path} surface_name",
                              fix="survey a named surface, e.g. palpate simulate --surface "
                                  "curved_ramp (thesis surface 5)")
        scenario.surface.name = name
        scenario.surface.mesh = ""
    else:
        import sys

        truth = (f"mesh {scenario.surface.mesh}" if scenario.surface.mesh
                 else f"surface {scenario.surface.name!r}")
        print(f"palpate texture: {metrics_path} does not exist (not a `palpate simulate` "
              f"survey?): assuming the {truth} of {args.scenario or 'the default scenario'} "
              "is the surface surveyed", file=sys.stderr)
    if args.seed is not None:
        scenario.seed = int(args.seed)
    validate(scenario, where=args.scenario or "scenario")
    estimate = estimate_from_arrays(p, n, lines, idx, method="gp")
    return scenario, estimate, (p, n, lines, idx), region


def plan_from_survey(args, scenario, estimate, region):
    """The slide plan along x over the surveyed region (shrunk by the pad margin), downhill."""
    from palpate.texture_record import plan_over_survey

    return plan_over_survey(estimate, region, speed_mm_s=args.speed, depth_mm=args.depth,
                            y=args.y, force_limit_N=scenario.survey.force_limit_N,
                            q_start=scenario.servo.q0, survey_where=str(args.survey))


# ---- the run -------------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    from palpate.diagrams.station import station_surface
    from palpate.diagrams.texture import run_texture_slide
    from palpate.systems.texture import TEXTURES
    from palpate.systems.texture_features import stream_spectra, texture_features, train_classifier

    from palpate.fileio import claim_output_dir

    textures = check_args(args)
    # Before the slides run, not after (nothing would be saved); never into the survey read
    # (its report/ and streams/ would be replaced) nor another command's directory.
    claim_output_dir(args.out, command=TOOL, inputs=[args.survey, args.scenario])
    scenario, estimate, _, region = load_survey(args)
    plan = plan_from_survey(args, scenario, estimate, region)
    surface = station_surface(scenario)
    print(f"texture: training the classifier on synthetic slides at {args.speed:g} mm/s",
          file=sys.stderr)
    clf = train_classifier(surface, scenario, speeds_m_s=[plan.speed_m_s], x_start=plan.x_start,
                           x_end=plan.x_end, y0=plan.y0)
    results = {}
    for name in textures:
        print(f"texture: sliding over texture {name} ({plan.length_m * 1e3:.0f} mm at "
              f"{args.speed:g} mm/s)", file=sys.stderr)
        res = run_texture_slide(scenario, plan, texture=TEXTURES[name],
                                force_limit_N=scenario.survey.force_limit_N)
        entry = {"run": res, "spectra": None, "prediction": None}
        if res.phase == "DONE":
            entry["spectra"] = stream_spectra(res.streams)
            feats = texture_features(res.streams)
            entry["distances"] = clf.distances(feats[None])[0]
            entry["prediction"] = clf.predict(feats[None])[0]
        results[name] = entry
    summary = write_outputs(args.out, plan, results, clf, scenario)
    status = 0
    for name, e in results.items():
        r = e["run"]
        if r.phase != "DONE":
            print(f"texture {name}: safety stop: {r.stop_reason}", file=sys.stderr)
            status = 1
            continue
        s = e["spectra"]
        print(f"texture {name}: predicted {e['prediction']}; dominant spatial frequency "
              f"pressure {s['pressure'].k_dominant:.0f} /m, accel {s['accel'].k_dominant:.0f} /m, "
              f"gyro {s['gyro'].k_dominant:.0f} /m (grating {1 / TEXTURES[name].spacing_m:.0f} /m);"
              f" sim {r.sim_time_s:.1f} s in {r.wall_time_s:.1f} s wall")
    print(f"-> {args.out}/ (report/texture.json, report/*.png, streams/, spectra/); "
          f"accuracy {summary['accuracy']}")
    return status


# ---- outputs -------------------------------------------------------------------------------------
STREAMS_README = """# Texture slide streams

One folder per texture, CSV files with a header naming each column and its unit; rows at each
sensor's own rate (IMU 100 Hz, barometer 50 Hz). Frames: W base, S sensor (docs/ARCHITECTURE.md).

- `imu.csv`: `t_s`, `ax,ay,az_S_mps2`, `gx,gy,gz_S_radps`, `mx,my,mz_S_uT` (the contract ports,
  texture vibration included).
- `barometer.csv`: `t_s`, `pressure_kPa`.
- `arm.csv`: `t_s`, `q1..q4_measured_rad`, `q1..q4_command_rad`, `phase` (index into
  MOVE, DESCEND, SETTLE, SLIDE, SETTLE_END, LIFT, DONE, STOPPED).
- `truth.csv` (simulation only): `t_s`, `x_F_m,y_F_m,z_F_m` (true face centre),
  `compression_N` (pad force along z_S), `u_m` (texture height under the riding edge, gated),
  `x_m` (pad edge displacement), `theta_rad` (rock angle), `dp_kPa` (pressure added).
"""


def _csv(path: Path, header: list[str], cols: list) -> None:
    import io

    n = min(len(c) for c in cols)
    data = np.column_stack([np.asarray(c, float)[:n].reshape(n, -1) for c in cols])
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    path.write_text(buf.getvalue(), encoding="utf-8")


def _write_streams(folder: Path, logs: dict) -> None:
    folder.mkdir(parents=True)
    t, a = logs["imu_accel_S"]
    _csv(folder / "imu.csv", ["t_s", "ax_S_mps2", "ay_S_mps2", "az_S_mps2", "gx_S_radps",
                              "gy_S_radps", "gz_S_radps", "mx_S_uT", "my_S_uT", "mz_S_uT"],
         [t, a, logs["imu_gyro_S"][1], logs["imu_mag_S"][1]])
    tb, pb = logs["pressure_kPa"]
    _csv(folder / "barometer.csv", ["t_s", "pressure_kPa"], [tb, pb])
    tq, q = logs["arm_position_measured"]
    _csv(folder / "arm.csv", ["t_s"] + [f"q{i}_measured_rad" for i in range(1, 5)]
         + [f"q{i}_command_rad" for i in range(1, 5)] + ["phase"],
         [tq, q, logs["arm_position_command"][1], logs["phase"][1]])
    if "sim_X_WF_true" in logs:
        tf, F = logs["sim_X_WF_true"]
        _csv(folder / "truth.csv", ["t_s", "x_F_m", "y_F_m", "z_F_m", "compression_N", "u_m",
                                    "x_m", "theta_rad", "dp_kPa"],
             [tf, F[:, :3], logs["sim_pad_compression_N"][1], logs["sim_texture_state"][1]])


def write_outputs(out, plan, results: dict, clf, scenario) -> dict:
    """Everything into ``out`` atomically; returns the summary written to texture.json."""
    from palpate.fileio import atomic_output_dir
    from palpate.systems.texture import TEXTURES
    from palpate.recordings import recording_text
    from palpate.systems.texture_features import band_energies, spatial_edges
    from palpate.texture_learning import recording_from_logs
    from palpate.texture_record import recording_window

    edges = spatial_edges()
    summary = {"plan": plan.to_json(), "seed": scenario.seed,
               "surface": scenario.surface.name, "classifier": clf.to_json(),
               "spatial_band_edges_per_m": edges.tolist(), "runs": {}}
    correct = []
    with atomic_output_dir(out, command=TOOL) as tmp:
        (tmp / "streams").mkdir()
        (tmp / "streams" / "README.md").write_text(STREAMS_README, encoding="utf-8")
        (tmp / "spectra").mkdir()
        rep = tmp / "report"
        rep.mkdir()
        for name, e in results.items():
            r = e["run"]
            _write_streams(tmp / "streams" / name, r.logs)
            # The slide as a recording (palpate.recordings): a labelled set of one.
            t_rec, cols = recording_from_logs(r.logs, recording_window(plan))
            (tmp / "recordings" / name).mkdir(parents=True)
            (tmp / "recordings" / name / f"sim_s{scenario.seed}.csv").write_text(
                recording_text(t_rec, cols), encoding="utf-8")
            entry = {"phase": r.phase, "stop_reason": r.stop_reason,
                     "max_pressure_excess_kPa": r.max_excess_kPa,
                     "pressure_baseline_kPa": r.baseline_kPa, "sim_time_s": r.sim_time_s,
                     "wall_time_s": r.wall_time_s,
                     "grating_spatial_frequency_per_m": 1.0 / TEXTURES[name].spacing_m}
            if "sim_pad_compression_N" in r.logs:
                tc, c = r.logs["sim_pad_compression_N"]
                w = (tc >= r.streams.window[0]) & (tc <= r.streams.window[1])
                entry["slide_force_N"] = {"mean": float(c[w].mean()), "min": float(c[w].min()),
                                          "max": float(c[w].max())}
            if e["spectra"] is not None:
                sp = e["spectra"]
                rows, header = [], ["stream", "f_Hz", "k_per_m", "psd"]
                for sname, s in sp.items():
                    rows += [f"{sname},{f:.6g},{k:.6g},{p:.6g}" for f, k, p in zip(s.f, s.k, s.P)]
                (tmp / "spectra" / f"{name}.csv").write_text(
                    ",".join(header) + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
                entry["streams"] = {
                    sname: {"f_dominant_Hz": s.f_dominant, "k_dominant_per_m": s.k_dominant,
                            "band_energies": band_energies(s.k, s.P * plan.speed_m_s,
                                                           edges).tolist()}
                    for sname, s in sp.items()}
                entry["predicted"] = e["prediction"]
                entry["centroid_distances"] = dict(zip(clf.classes_,
                                                       map(float, e["distances"])))
                correct.append(e["prediction"] == name)
                plot_run(rep / f"{name}_spectra.png", name, r.streams, sp)
            summary["runs"][name] = entry
        summary["accuracy"] = (f"{sum(correct)}/{len(correct)}" if correct else "n/a")
        if len(results) > 1:
            plot_comparison(rep, {n: e for n, e in results.items() if e["spectra"] is not None})
        (rep / "texture.json").write_text(json.dumps(summary, indent=1, default=float) + "\n",
                                          encoding="utf-8")
    return summary


_SENSORS = (("pressure", "Barometer", "pressure [kPa]"),
            ("accel", "Accelerometer", "specific force [m/s$^2$]"),
            ("gyro", "Gyroscope", "angular rate [rad/s]"),
            ("mag", "Magnetometer", "field [uT]"))


def _series(streams, name):
    x, fs = streams.segment(name)
    t0 = streams.window[0]
    if name == "pressure":
        t = streams.t_baro[(streams.t_baro >= t0) & (streams.t_baro <= streams.window[1])]
    else:
        t = streams.t_imu[(streams.t_imu >= t0) & (streams.t_imu <= streams.window[1])]
    return t - t0, np.asarray(x)


def plot_run(path: Path, name: str, streams, spectra) -> None:
    """Each stream over the slide (left) and its Welch spectrum against spatial frequency
    (right), with the gratings' spatial frequencies marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from palpate.systems.texture import TEXTURES

    fig, axes = plt.subplots(4, 2, figsize=(11, 10))
    for row, (key, title, unit) in enumerate(_SENSORS):
        t, x = _series(streams, key)
        ax = axes[row, 0]
        if x.ndim == 1:
            ax.plot(t, x, lw=0.8)
        else:
            for j, lab in enumerate("xyz"):
                ax.plot(t, x[:, j] - np.mean(x[:, j]), lw=0.8, label=f"{lab} (mean removed)")
            ax.legend(fontsize=7, loc="upper right")
        ax.set_title(f"{title}, texture {name}")
        ax.set_xlabel("time in slide [s]")
        ax.set_ylabel(unit)
        s = spectra[key]
        ax = axes[row, 1]
        ax.semilogy(s.k, np.maximum(s.P, 1e-30), lw=1.0)
        for tn, tx in TEXTURES.items():
            ax.axvline(1 / tx.spacing_m, color="0.6", ls=":", lw=0.8)
            ax.text(1 / tx.spacing_m, 1.0, tn, transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=7, color="0.4")
        ax.axvline(s.k_dominant, color="C3", lw=0.8)
        ax.set_xlim(0, 1500)
        ax.set_xlabel("spatial frequency f / v [1/m]")
        ax.set_ylabel("PSD [unit$^2$/Hz]")
        ax.set_title(f"{title} spectrum: peak {s.k_dominant:.0f} /m ({s.f_dominant:.2f} Hz)",
                     fontsize=9, pad=12)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_comparison(rep: Path, results: dict) -> None:
    """Per sensor, each texture's stream over the slide (one row each, axes with their means
    removed) and the spectra overlaid against spatial frequency (thesis figures 5.122-5.129
    compare A with B and C with D per sensor; here all four)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(results)
    for key, title, unit in _SENSORS:
        fig = plt.figure(figsize=(12, 1.6 + 1.7 * len(names)))
        grid = fig.add_gridspec(len(names), 2)
        spec_ax = fig.add_subplot(grid[:, 1])
        for i, name in enumerate(names):
            e = results[name]
            t, x = _series(e["run"].streams, key)
            ax = fig.add_subplot(grid[i, 0])
            if x.ndim == 1:
                ax.plot(t, x - np.mean(x), lw=0.8, color=f"C{i}")
            else:
                for j, lab in enumerate("xyz"):
                    ax.plot(t, x[:, j] - np.mean(x[:, j]), lw=0.7, label=lab)
                if i == 0:
                    ax.legend(fontsize=7, loc="upper right", ncol=3)
            ax.set_ylabel(f"{name}: {unit}", fontsize=8)
            if i == 0:
                ax.set_title(f"{title} comparison (means removed)")
            if i == len(names) - 1:
                ax.set_xlabel("time in slide [s]")
            s = e["spectra"][key]
            spec_ax.semilogy(s.k, np.maximum(s.P, 1e-30), lw=1.0, color=f"C{i}",
                             label=f"texture {name} (peak {s.k_dominant:.0f} /m)")
        spec_ax.set_xlim(0, 1500)
        spec_ax.set_xlabel("spatial frequency f / v [1/m]")
        spec_ax.set_ylabel("PSD [unit$^2$/Hz]")
        spec_ax.set_title(f"{title} spectra")
        spec_ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(rep / f"compare_{key}.png", dpi=90)
        plt.close(fig)
