"""``palpate texture``: slide the pad over a surveyed surface and name its texture (thesis 5.3).

``palpate texture --survey DIR`` (the simulated slide: palpate.app.texture.slide) and the
actions record, train, classify, evaluate, generate, plates (palpate.app.texture.actions). This
module only parses, calls one of those and prints (docs/texture.md).
"""

from __future__ import annotations

import argparse


def _call(name: str):
    """The run function of an action: palpate.app.texture.actions.<name>, its lines printed."""
    def run(args: argparse.Namespace) -> int:
        from palpate.app.texture import actions

        for line in getattr(actions, name)(args):
            print(line)
        return 0
    return run


def run(args: argparse.Namespace) -> int:
    """The simulated slide over a survey (no action)."""
    from palpate.app.texture.slide import run_simulated

    status, lines = run_simulated(args)
    for line in lines:
        print(line)
    return status


def _band_options(p) -> None:
    p.add_argument("--band", default=None, metavar="KMIN:KMAX",
                   help="spatial band of the features [1/m], e.g. 400:39000 (default: from each "
                        "channel's rate and the slides' speed, kept below its Nyquist)")
    p.add_argument("--bands", type=int, default=None, metavar="N",
                   help="log-spaced feature bands in the band (default 16)")
    p.add_argument("--l2", type=float, default=None,
                   help="L2 penalty (default: cross-validated over 0.001-1)")
    p.add_argument("--channels", default=None,
                   help="comma-separated channel names (default: every channel of every file)")
    p.add_argument("--speed", type=float, default=None, metavar="MM_S",
                   help="slide speed of recordings without x_E_m,y_E_m,z_E_m [mm/s]")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "texture", help="slide over a surveyed surface (simulated texture) and classify it",
        description=__doc__.splitlines()[0])
    a = p.add_argument
    a("--survey", default=None, help="output directory of palpate simulate (contacts.csv)")
    a("--texture", default="C",
      help="texture printed on the simulated surface: A, B, C, D or all (default %(default)s)")
    a("--speed", type=float, default=10.0,
      help="sliding speed along the surface [mm/s] (default %(default)s)")
    a("--seed", type=int, default=None, help="seed of the noise (default: the scenario's)")
    a("--out", default="out/texture", help="output directory (default %(default)s)")
    a("--scenario", default=None, help="scenario YAML (default: built-in defaults)")
    a("--y", type=float, default=None,
      help="y of the slide line in the base frame [m] (default: the survey's middle)")
    a("--depth", type=float, default=0.5,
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
    a = r.add_argument
    a("--arm-port", required=True, metavar="PORT", help="serial device of the Dynamixel bus")
    a("--sensor-port", required=True, metavar="PORT", help="serial device of the module")
    a("--survey", required=True, metavar="DIR",
      help="output directory of palpate deploy (contacts.csv, scenario.yaml)")
    a("--label", required=True, help="texture label: the recordings' folder name")
    a("--repeats", type=int, default=1, help="slides to record (default 1)")
    a("--session", default=None, help="session folder under the label (held out together)")
    a("--out", default="out/recordings", metavar="SET_DIR",
      help="labelled set to add to (default %(default)s)")
    a("--speed", type=float, default=10.0, help="speed along the surface [mm/s]")
    a("--depth", type=float, default=0.5, help="face target below the estimate [mm]")
    a("--y", type=float, default=None, help="y of the slide line [m]")
    a("--scenario", default=None, help="scenario YAML (default: the survey's own scenario.yaml)")
    a("--real-time-rate", type=float, default=1.0, metavar="R",
      help="pace at R x the wall clock (below 1 only for hardware in the loop)")
    a("--dry-run", action="store_true", help="preflight and plan only; do not move the arm")
    r.set_defaults(func=_call("record"))

    t = actions.add_parser("train", help="train a texture classifier on a labelled set",
                           description="Train on SET_DIR (one sub-folder of recordings per "
                                       "label); write MODEL.json.")
    t.add_argument("set_dir", metavar="SET_DIR")
    t.add_argument("--out", required=True, metavar="MODEL.json")
    t.add_argument("--threshold", type=float, default=None,
                   help="confidence floor of a known label (default: none; novelty decides)")
    _band_options(t)
    t.set_defaults(func=_call("train"))

    c = actions.add_parser("classify", help="label recordings with a trained model",
                           description="A label and a confidence per recording.")
    c.add_argument("model", metavar="MODEL.json")
    c.add_argument("files", nargs="+", metavar="RECORDING.csv")
    c.add_argument("--threshold", type=float, default=None,
                   help="confidence floor of a known label (default: the model's)")
    c.add_argument("--novelty", type=float, default=None, metavar="DISTANCE",
                   help="unknown when the novelty distance is beyond DISTANCE (default: the "
                        "model's calibrated limit)")
    c.add_argument("--no-novelty", action="store_true",
                   help="label by confidence alone (ignore the model's calibrated novelty limit)")
    c.set_defaults(func=_call("classify"))

    e = actions.add_parser("evaluate", help="held-out accuracy on a labelled set, vs the "
                                            "Welch + nearest-centroid baseline",
                           description="Leave one recording (or session) out; accuracy, "
                                       "per-class recall, confusion-matrix PNG.")
    e.add_argument("set_dir", metavar="SET_DIR")
    e.add_argument("--out", default="out/texture_eval", metavar="DIR",
                   help="for evaluate.json, confusion.png (default %(default)s)")
    _band_options(e)
    e.set_defaults(func=_call("evaluate"))

    g = actions.add_parser("generate", help="write a labelled set of recordings with the "
                                             "statistics of a real tactile sensor",
                           description="Ten textures slid at 20-50 mm/s by a sensor with "
                                       "high-rate vibration, pressure and positions at lower "
                                       "rates (palpate.app.texture.generator).")
    a = g.add_argument
    a("--out", required=True, metavar="SET_DIR")
    a("--rate", type=float, default=2200.0, metavar="HZ",
      help="vibration (row) rate [Hz], 200-3000 (default %(default)s)")
    a("--trials", type=int, default=10, help="recordings per texture (default 10)")
    a("--seed", type=int, default=0, help="seed of every draw (default 0)")
    a("--speed", default="23:27", metavar="LO:HI",
      help="range of the trials' sliding speeds [mm/s] (default %(default)s)")
    a("--vibration-channels", type=int, default=1, choices=(1, 2),
      help="vibration sensors (2: a second one with another resonance)")
    g.set_defaults(func=_call("generate"))

    pl = actions.add_parser("plates", help="printable STL plates of textures A-D",
                            description="STL plates of the thesis's textures (figure 5.120).")
    pl.add_argument("--out", required=True, metavar="DIR")
    pl.add_argument("--texture", default="all", help="A, B, C, D or all (default all)")
    pl.add_argument("--surface", default=None,
                    help="print on this named truth surface (thesis: curved_ramp), not flat")
    pl.set_defaults(func=_call("plates"))
