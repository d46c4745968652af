"""The names of the surface estimation methods, importable without numpy or Drake.

The command line lists them in ``--help`` (``palpate estimate --help`` must stay fast), and
:mod:`palpate.systems.surface_estimator` dispatches on them; the methods themselves are
described there. No frames or units here: names only.
"""

#: The thesis's mid control point rules (4.3): m1..m4 and its choice, ``highest`` along z_W.
MIDDLE_RULES = ("m1", "m2", "m3", "m4", "highest")

METHODS = (("gp",) + tuple(f"thesis-{r}" for r in MIDDLE_RULES)
           + tuple(f"thesis-literal-{r}" for r in MIDDLE_RULES))
#: The method bench/bench_surface.py shows best (lowest RMSE at every grid and noise level).
DEFAULT_METHOD = "gp"


def parse_method(method: str) -> tuple[str, bool, str]:
    """``"thesis-literal-m2"`` -> ("thesis", False, "m2"); ``"gp"`` -> ("gp", True, "")."""
    if method not in METHODS:
        raise ValueError(f"method {method!r} is not one of {', '.join(METHODS)}")
    if method == "gp":
        return "gp", True, ""
    parts = method.split("-")
    return "thesis", parts[1] != "literal", parts[-1]
