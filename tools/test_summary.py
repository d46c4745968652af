"""The one summary at the end of ``make test`` (tools/run_tests.sh).

    python tools/test_summary.py --ruff RC  NAME RC LOG  [NAME RC LOG ...]

For each pytest stage: its own final line (``== 830 passed, 2 skipped in 212.3s ==``) read from
its log, or what happened when there is none (it crashed before the summary). Then one line in
pytest's own format adding every stage up, the last line printed (CI reads its "N passed").
Exit status 0 when ruff and every stage passed, else 1. Standard library only.
"""

from __future__ import annotations

import re
import sys

SUMMARY = re.compile(r"^=+ (?P<body>.*?) in (?P<secs>[0-9.]+)s(?: \([0-9:]+\))? =+$")
ANSI = re.compile(r"\x1b\[[0-9;]*m")
COUNT = re.compile(r"(?P<n>\d+) (?P<what>[a-z]+)")
ORDER = ("failed", "passed", "skipped", "deselected", "xfailed", "xpassed", "warnings",
         "errors")


def stage_summary(text: str) -> tuple[dict[str, int], float] | None:
    """({outcome: count}, seconds) of the last pytest summary line in ``text``, or None."""
    found = None
    for line in text.splitlines():
        m = SUMMARY.match(ANSI.sub("", line).strip())
        if m:
            found = m
    if found is None:
        return None
    counts: dict[str, int] = {}
    for part in found.group("body").split(","):
        m = COUNT.search(part)
        if m:
            what = {"warning": "warnings", "error": "errors"}.get(m.group("what"), m.group("what"))
            counts[what] = counts.get(what, 0) + int(m.group("n"))
    return counts, float(found.group("secs"))


def combined_line(counts: dict[str, int], seconds: float) -> str:
    def word(k: str, n: int) -> str:  # pytest's own: "1 warning", "2 warnings", "1 error"
        return k[:-1] if n == 1 and k in ("warnings", "errors") else k

    parts = [f"{counts[k]} {word(k, counts[k])}" for k in ORDER if counts.get(k)]
    parts += [f"{v} {k}" for k, v in counts.items() if k not in ORDER and v]
    body = f" {', '.join(parts) or 'no tests ran'} in {seconds:.2f}s "
    return body.center(78, "=")


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] != "--ruff" or (len(argv) - 2) % 3:
        print(__doc__, file=sys.stderr)
        return 2
    ruff_rc = int(argv[1])
    total: dict[str, int] = {}
    seconds = 0.0
    ok = ruff_rc == 0
    print()
    print(" make test: summary ".center(78, "="))
    print(f"ruff: {'passed' if ruff_rc == 0 else f'FAILED (exit {ruff_rc}; its findings above)'}")
    for k in range(2, len(argv), 3):
        name, rc, log = argv[k], int(argv[k + 1]), argv[k + 2]
        try:
            with open(log, encoding="utf-8", errors="replace") as file:
                text = file.read()
        except OSError:
            text = ""
        found = stage_summary(text)
        # pytest's 5: no tests collected (a stage may be empty), not a failure.
        passed = rc in (0, 5)
        ok = ok and passed
        if found is None:
            print(f"{name}: {'passed' if passed else 'FAILED'} (exit {rc}; no pytest summary: "
                  "it stopped before reporting, see above)")
            if not passed:
                total["errors"] = total.get("errors", 0) + 1
            continue
        counts, secs = found
        seconds += secs
        for key, n in counts.items():
            total[key] = total.get(key, 0) + n
        print(f"{name}: {'passed' if passed else 'FAILED'} (exit {rc}): "
              f"{combined_line(counts, secs).strip('= ')}")
    print(f"make test: {'every stage passed' if ok else 'FAILED (the stages above say which)'}")
    print(combined_line(total, seconds))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
