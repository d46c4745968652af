"""The CLI's shell: discovery of subcommands, version, errors without a traceback."""

import subprocess
import sys

from palpate.cli import build_parser


def test_every_command_module_registers_a_subcommand():
    parser = build_parser()
    actions = [a for a in parser._actions if a.dest == "command"]
    assert actions, "no subcommands registered"


def test_version_runs_as_a_module():
    out = subprocess.run([sys.executable, "-m", "palpate", "--version"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.startswith("palpate ")


def _modules_after(argv):
    """The modules a fresh interpreter has imported after ``palpate ARGV`` (help exits 0)."""
    code = ("import sys\nfrom palpate.cli import main\ntry:\n    main(sys.argv[1:])\n"
            "except SystemExit:\n    pass\nprint('\\n'.join(sorted(sys.modules)), file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                         check=True)
    return set(out.stderr.split())


def test_help_imports_no_command_and_no_drake():
    modules = _modules_after(["--help"])
    assert "pydrake" not in modules
    assert not any(m.startswith("palpate.commands.") for m in modules)
    assert "palpate.systems.gp_surface" not in modules and "matplotlib" not in modules


def test_fuse_help_imports_only_its_command():
    modules = _modules_after(["fuse", "--help"])
    assert "palpate.commands.fuse" in modules
    assert {m for m in modules if m.startswith("palpate.commands.")} == {"palpate.commands.fuse"}
    assert "pydrake" not in modules and "numpy" not in modules


def test_the_lazy_listing_says_what_each_command_registers():
    # command_summaries reads the help= of each add_parser from the source; the full parser
    # (every module imported) must show the same lines.
    from palpate.cli import command_summaries

    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.dest == "command"]
    registered = {choice.dest: choice.help for choice in sub._choices_actions}
    assert registered == command_summaries()
