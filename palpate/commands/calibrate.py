"""``palpate calibrate [sensors | pad]``: measure the tactile module's calibration.

Usage::

    palpate calibrate --arm-port /dev/ttyUSB0 --sensor-port /dev/ttyACM1 [--out calibration.yaml]
    palpate calibrate --simulated [--scenario FILE] [--out calibration.yaml]
    palpate calibrate pad CONTACTS.csv (--sphere X,Y,Z,R | --surface sphere_cap) [--out FILE]

What each target does: :data:`SENSORS_DESCRIPTION` and :data:`PAD_DESCRIPTION` below (what
``palpate calibrate --help`` and ``palpate calibrate pad --help`` print).
"""

from __future__ import annotations

from palpate.errors import input_error

# What each target does: the description its --help prints.
SENSORS_DESCRIPTION = """\
With the pad in the air and nothing within 40 cm of the arm: the gyroscope bias and the
barometer's baseline and drift at rest (``--rest`` seconds), then a sequence of 25 poses that
turn the pad through space for the magnetometer's hard and soft iron (ellipsoid fit) and the
chip's alignment in the pad (gravity against forward kinematics, thesis 3.3.4). Writes the
calibration YAML that ``palpate deploy`` and ``palpate simulate`` read with ``--calibration``.
The library is :mod:`palpate.app.calibration`; targets other than ``sensors`` register in
:data:`TARGETS`."""
PAD_DESCRIPTION = """\
``pad`` fits the pad's measurement model (docs/surface.md, "The pad measurement model") on a
survey of a reference sphere: in simulation ``palpate simulate --surface sphere_cap`` and
``--surface sphere_cap`` here; on the arm a calibration ball whose centre and radius in the base
frame W (metres) are given with ``--sphere``. It writes the YAML (tilt arm, face offset and their
residuals) that ``palpate estimate --pad-calibration FILE`` applies (library:
:mod:`palpate.app.pad_calibration`)."""

PAD_USAGE = "palpate calibrate pad CONTACTS.csv (--sphere X,Y,Z,R | --surface sphere_cap) " \
            "[--out FILE]"


def _add_pad_arguments(p) -> None:
    """The arguments of ``calibrate pad`` (on the calibrate parser and on its help page)."""
    p.add_argument("contacts", nargs="?", default=None,
                   help="pad only: contacts CSV of the sphere survey (line,index,x,y,z,nx,ny,nz; "
                        "metres, frame W)")
    ref = p.add_mutually_exclusive_group()
    ref.add_argument("--sphere", help="pad only: X,Y,Z,R, the reference ball's centre and radius "
                                      "in W [m]")
    ref.add_argument("--surface", help="pad only: a named sphere truth surface (sphere_cap)")


def pad_help_parser():
    """The parser whose help ``palpate calibrate pad --help`` prints (the pad's own usage)."""
    import argparse

    p = argparse.ArgumentParser(prog="palpate calibrate pad", usage=PAD_USAGE,
                                description=PAD_DESCRIPTION)
    _add_pad_arguments(p)
    p.add_argument("--out", metavar="FILE", default=None,
                   help="pad calibration YAML to write (default out/pad_calibration.yaml)")
    return p


def _help_action():
    import argparse

    class TargetHelp(argparse.Action):
        """-h/--help: the pad's help after ``pad``, the sensors calibration's otherwise."""

        def __init__(self, option_strings, dest, **kwargs):
            super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                             help="show this help message and exit (after pad: the pad's)")

        def __call__(self, parser, namespace, values, option_string=None):
            chosen = pad_help_parser() if getattr(namespace, "target", None) == "pad" else parser
            chosen.print_help()
            parser.exit()

    return TargetHelp


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="calibrate the tactile module's sensors with the arm",
        description=SENSORS_DESCRIPTION, add_help=False)
    p.add_argument("-h", "--help", action=_help_action())
    p.add_argument("target", nargs="?", default="sensors", choices=sorted(TARGETS),
                   help="what to calibrate (default: sensors; `palpate calibrate pad --help` "
                        "for the pad)")
    _add_pad_arguments(p)
    p.add_argument("--arm-port", metavar="PORT", default=None,
                   help="serial device of the Dynamixel bus (U2D2), e.g. /dev/ttyUSB0")
    p.add_argument("--sensor-port", metavar="PORT", default=None,
                   help="the module's data port, e.g. /dev/ttyACM1")
    p.add_argument("--simulated", action="store_true",
                   help="calibrate the simulated station of --scenario instead (no ports): "
                        "the file palpate simulate --calibration reads")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario YAML whose hardware: section applies (IDs, profiles)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="calibration file to write (default calibration.yaml; pad: "
                        "out/pad_calibration.yaml)")
    p.add_argument("--rest", type=float, default=5.0, metavar="S",
                   help="seconds at rest for the gyroscope bias and barometer (default 5)")
    p.add_argument("--dwell", type=float, default=0.5, metavar="S",
                   help="seconds recorded at each pose (default 0.5)")
    p.add_argument("--real-time-rate", type=float, default=1.0, metavar="R",
                   help="stretch the waits by 1/R (hardware in the loop only; default 1)")
    p.set_defaults(func=run)


def run_sensors(args) -> int:
    from palpate.app.calibration import calibrate_from_options

    for option in ("contacts", "sphere", "surface"):
        if getattr(args, option) is not None:
            raise input_error(f"{option} is given for the sensors calibration",
                              where=option if option == "contacts" else f"--{option}",
                              fix="use it with `palpate calibrate pad`")
    path, result = calibrate_from_options(
        simulated=args.simulated, scenario_path=args.scenario, arm_port=args.arm_port,
        sensor_port=args.sensor_port, out=args.out or "calibration.yaml", rest_s=args.rest,
        dwell_s=args.dwell, rate=args.real_time_rate)
    cal = result.calibration
    for message in result.messages:
        print(f"note: {message}")
    print(f"gyroscope bias {[round(v, 5) for v in cal.gyro.bias_rad_s]} rad/s "
          f"({result.rest_samples} samples at rest)")
    print(f"barometer baseline {cal.barometer.baseline_kPa:.3f} kPa, drift "
          f"{cal.barometer.drift_kPa_per_s * 60:+.4f} kPa/min, noise {cal.barometer.noise_kPa:.3f}")
    print(f"magnetometer hard iron {[round(v, 2) for v in cal.magnetometer.hard_iron_uT]} uT, "
          f"field {cal.magnetometer.field_uT:.1f} uT, fit residual "
          f"{cal.magnetometer.residual_uT:.2f} uT over {result.poses} poses")
    print(f"chip alignment q_SC {[round(v, 4) for v in cal.alignment.q_SC]}, residual "
          f"{cal.alignment.residual_deg:.2f} deg")
    print(f"calibration: {path} (use it with --calibration {path})")
    return 0


def run_pad(args) -> int:
    from palpate.app.pad_calibration import calibrate_pad_from_options

    cal, out = calibrate_pad_from_options(args.contacts, args.out, sphere=args.sphere,
                                          surface=args.surface)
    print(f"pad calibration from {cal.contacts} contacts on {cal.reference}: tilt arm "
          f"{1e3 * cal.tilt_arm_m:.2f} mm (residual {1e3 * cal.offset_residual_m:.2f} mm), face "
          f"offset {1e3 * cal.face_offset_m:+.3f} mm (std {1e3 * cal.face_offset_std_m:.3f} mm) "
          f"-> {out}")
    return 0


TARGETS = {"sensors": run_sensors, "pad": run_pad}


def run(args) -> int:
    return TARGETS[args.target](args)
