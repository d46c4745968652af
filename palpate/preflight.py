"""Preflight checks of a survey plan against the arm and the simulated surface (frame W, metres).

Shared by ``palpate simulate``, ``palpate deploy`` and the benchmarks: each raises
:class:`palpate.errors.InputError` naming the scenario key and the fix before anything moves.
"""

from __future__ import annotations

from palpate.errors import UnreachableError, input_error


CLEARANCE_M = 0.01
"""Least clearance of the pad face over the surface's highest point at the safe height [m]."""


def check_clearance(scenario, *, where: str) -> None:
    """The safe height must clear the simulated surface's top (the controller cannot know it;
    in transit a touch is an unexpected contact and stops the survey)."""
    from palpate.diagrams.station import station_surface

    top = station_surface(scenario).height_range(n=41)[1]
    safe = scenario.table.top_z + scenario.survey.safe_height_m
    if safe < top + CLEARANCE_M:
        need = top + CLEARANCE_M - scenario.table.top_z
        raise input_error(
            f"survey.safe_height_m {scenario.survey.safe_height_m:.3f} m puts the pad at z = "
            f"{safe:.3f} m in transit, but the surface rises to z = {top:.3f} m", where=where,
            fix=f"set survey.safe_height_m to at least {need:.3f} m (e.g. in a --scenario file)")


def check_reach(scenario, plan, *, where: str) -> None:
    """Every target reachable, pointing down, at the safe height and 1 cm above the table."""
    from palpate.models.tactile_module import P_EF
    from palpate.systems.arm_ik import reachable_x_intervals, solve_probe_ik

    top = scenario.table.top_z
    for z in (top + scenario.survey.safe_height_m, top + 0.01):
        for tg in plan:
            try:
                solve_probe_ik((tg.x, tg.y, z), p_ET=P_EF)
            except UnreachableError as e:
                spans = reachable_x_intervals(tg.y, z, step=2e-3, tol=1e-4)
                span = ", ".join(f"{a:.3f}..{b:.3f}" for a, b in spans)
                fix = (f"keep x within {span} m at y={tg.y:.3f} m" if span else
                       f"nothing is reachable pointing down at y={tg.y:.3f} m, z={z:.3f} m: "
                       "lower survey.safe_height_m or move the region")
                raise input_error(
                    f"probe (line {tg.line}, index {tg.index}) at x={tg.x:.3f}, y={tg.y:.3f} m "
                    f"is out of the arm's reach at z={z:.3f} m ({e})", where=where,
                    fix=fix) from None
