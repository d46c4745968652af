"""Adaptive probing benchmark (issue 8): probes needed for a vertical RMSE, adaptive vs grids.

Truth: :mod:`palpate.models.surfaces` (the estimation issue's set: thesis analogues 1-5, the
lying cylinder, the sphere cap, the peanut and three YCB windows). Contacts are sampled from the
truth at the probed (x, y): the point on the surface and its normal (for the scanned YCB meshes
the pad-sized plane fit, ``Surface.pad_normal``, as in bench/bench_surface.py), exact or with
noise N(0, 0.5 mm) per position axis and a normal tilt N(0, 3 deg) about a random tangent axis,
over several seeds. The estimate is the normal-aware GP (:mod:`palpate.systems.gp_surface`) in
both arms of the comparison. Errors are vertical (z_W) over a 40 x 40 grid of the region inset by
2 % of its size.

- Adaptive: :class:`palpate.systems.adaptive.AdaptivePlanner` with a 2 x 2 seed grid, run to the
  budget (tolerance 0). "Probes needed" for an RMSE r: the smallest k after which the RMSE stays
  at or below r up to the budget (the mean RMSE curve over the seeds when noisy).
- Best regular grid: every L x P grid (lines x points, 2..9 each; quick 2..6) over the region,
  boundary included; the fewest probes whose RMSE (mean over the seeds) is at or below r. This
  is an oracle choice of shape, which no survey can make in advance.
- Target (issue 8): adaptive needs at most half the probes of the best regular grid.
- Stopping rule check: where the planner's predicted error (RMS of the GP std) first falls to r,
  the true RMSE there.

Usage: ``python -m bench --only adaptive [--quick]`` or
``python bench/bench_adaptive.py [--quick] [--plot docs/adaptive_probes.png]``.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import tempfile
import time

import numpy as np

from palpate.models import surfaces as truth_surfaces
from palpate.systems.adaptive import AdaptivePlanner, PlannerConfig, calibration_z
from palpate.systems.contact import Contact
from palpate.systems.gp_surface import fit_gp_surface

#: Surfaces whose detail is local (issue 16: at most half the best grid's probes) and uniform
#: ones (no more than the best grid); the rest are reported without a target.
LOCAL_SURFACES = ("corner_bump", "corner_step")
UNIFORM_SURFACES = ("tilted_plane", "sphere_cap", "waves")
SURFACES = LOCAL_SURFACES + UNIFORM_SURFACES + ("convex_peak", "many_bumps",
                                                "ycb_mustard_bottle")
QUICK_SURFACES = ("corner_bump", "tilted_plane", "waves")
TOLERANCES_M = (0.5e-3, 0.2e-3)
NOISE_P_M = 0.5e-3
NOISE_N_RAD = np.radians(3.0)
SEED_GRID = (2, 2)


def truth_contact(surf, x, y, rng=None):
    """Contact at (x, y) sampled from the truth (W, metres), noisy when ``rng`` is given."""
    p = np.asarray(surf.point(x, y), float).reshape(3)
    if isinstance(surf, truth_surfaces.MeshSurface):
        n = np.asarray(surf.pad_normal(x, y), float).reshape(3)
    else:
        n = np.asarray(surf.normal(x, y), float).reshape(3)
    if rng is not None:
        p = p + rng.normal(0.0, NOISE_P_M, 3)
        a = np.cross(n, rng.normal(size=3))
        a /= np.linalg.norm(a)
        ang = rng.normal(0.0, NOISE_N_RAD)
        n = n * np.cos(ang) + np.cross(a, n) * np.sin(ang)       # Rodrigues, a perpendicular to n
    return p, n / np.linalg.norm(n)


class Scorer:
    """Vertical RMSE [m] of an estimate over the inset 40 x 40 evaluation grid of a surface."""

    def __init__(self, surf):
        x0, y0, x1, y1 = surf.region
        mx, my = 0.02 * (x1 - x0), 0.02 * (y1 - y0)
        self.X, self.Y = np.meshgrid(np.linspace(x0 + mx, x1 - mx, 40),
                                     np.linspace(y0 + my, y1 - my, 40))
        self.Z = surf.height(self.X, self.Y)
        self.ok = np.isfinite(self.Z)

    def __call__(self, gp) -> float:
        e = gp.height(self.X, self.Y)[self.ok] - self.Z[self.ok]
        return float(np.sqrt(np.mean(e * e)))


def adaptive_curve(surf, budget: int, seed: int | None, score: Scorer):
    """Run the planner to the budget: (probes (K,), true RMSE (K,), predicted RMS (K,),
    calibration statistic (K,), targets). Entry k is the estimate on the first probes[k]
    contacts (the planner's own GP)."""
    rng = None if seed is None else np.random.default_rng(7919 * seed + 11)
    pl = AdaptivePlanner(surf.region, budget, 0.0, SEED_GRID)
    contacts, probes, errs, preds, czs, targets = [], [], [], [], [], []
    m = pl.config.check_probes
    while True:
        xy = pl.next_target(contacts)
        d = pl.last
        if d.gp is not None:
            probes.append(len(contacts))
            errs.append(score(d.gp))
            preds.append(d.predicted_rms_m)
            czs.append(calibration_z(np.array([c.p_W for c in contacts]),
                                     np.array([c.n_W for c in contacts]), d.gp, m))
        if xy is None:
            break
        targets.append(xy)
        p, n = truth_contact(surf, xy[0], xy[1], rng)
        contacts.append(Contact(0, len(contacts), p, n))
    if len(contacts) not in probes:                      # the budget stop fits no GP
        gp = fit_gp_surface([c.p_W for c in contacts], [c.n_W for c in contacts],
                            warm_start=pl.hyper, plane=pl.config.plane)
        probes.append(len(contacts))
        errs.append(score(gp))
        preds.append(float(np.sqrt(np.mean(gp.std(score.X, score.Y) ** 2))))
        czs.append(calibration_z(np.array([c.p_W for c in contacts]),
                                 np.array([c.n_W for c in contacts]), gp, m))
    return np.array(probes), np.array(errs), np.array(preds), np.array(czs), targets


def grid_errors(surf, shapes, seeds, score: Scorer) -> dict:
    """{(lines, points): mean RMSE over the seeds [m]} of the GP on each regular grid."""
    out = {}
    x0, y0, x1, y1 = surf.region
    for lines, points in shapes:
        xs, ys = np.linspace(x0, x1, points), np.linspace(y0, y1, lines)
        errs = []
        for seed in seeds:
            rng = None if seed is None else np.random.default_rng(104729 * seed + 3)
            pn = [truth_contact(surf, x, y, rng) for y in ys for x in xs]
            gp = fit_gp_surface([a for a, _ in pn], [b for _, b in pn])
            errs.append(score(gp))
        out[(lines, points)] = float(np.mean(errs))
    return out


def needed(probes: np.ndarray, errs: np.ndarray, tol: float) -> int | None:
    """Smallest probe count after which the error stays <= tol to the end of the curve."""
    above = np.nonzero(errs > tol)[0]
    if len(above) == 0:
        return int(probes[0])
    i = int(above[-1]) + 1
    return int(probes[i]) if i < len(probes) else None


def best_grid(errors: dict, tol: float):
    ok = [(l * p, l, p) for (l, p), e in errors.items() if e <= tol]
    return min(ok) if ok else None


def reached(a: int | None, budget: int) -> str:
    return f"not reached within budget {budget}" if a is None else f"{a} probes"


def run(quick: bool, plot_path: str | None = None) -> list[dict]:
    names = QUICK_SURFACES if quick else SURFACES
    budget = 30 if quick else 40
    noisy_seeds = (0, 1) if quick else (0, 1, 2)
    top = 6 if quick else 9
    shapes = list(itertools.product(range(2, top + 1), repeat=2))
    rows, figure_runs = [], {}
    hits = cases = 0
    cfg = PlannerConfig(region=(0, 0, 1, 1), budget=1, tolerance_m=0)
    z_max = cfg.check_z
    n_min = SEED_GRID[0] * SEED_GRID[1] + cfg.min_adaptive_probes   # the planner's guards
    t_start = time.perf_counter()
    for name in names:
        surf = truth_surfaces.get_surface(name)
        score = Scorer(surf)
        for noise, seeds in (("exact", (None,)), ("noisy", noisy_seeds)):
            curves = [adaptive_curve(surf, budget, s, score) for s in seeds]
            if noise == "exact":
                figure_runs[name] = curves[0][4]
            k_max = min(len(c[0]) for c in curves)
            probes = curves[0][0][:k_max]
            mean_err = np.mean([c[1][:k_max] for c in curves], axis=0)
            grids = grid_errors(surf, shapes, seeds, score)
            for tol in TOLERANCES_M:
                a = needed(probes, mean_err, tol)
                g = best_grid(grids, tol)
                factor = (0.5 if name in LOCAL_SURFACES else
                          1.0 if name in UNIFORM_SURFACES else None)
                if factor is None:
                    passed = None                         # reported, no target
                elif g is not None and a is not None:
                    passed = a <= factor * g[0]
                elif g is None and a is not None:
                    passed = True                         # no grid reaches it; adaptive does
                else:
                    passed = False
                if passed is not None:
                    cases += 1
                    hits += passed
                stops = []
                for pr, er, pd, cz, _ in curves:
                    i = np.nonzero((pd <= tol) & (cz <= z_max) & (pr >= n_min))[0]
                    stops.append(f"{int(pr[i[0]])} (true {1e3 * er[i[0]]:.2f} mm)" if len(i)
                                 else "none")
                stop_note = "; tolerance stop at " + ", ".join(stops)
                grid_note = (f"best grid {g[1]}x{g[2]} = {g[0]} probes" if g else
                             f"no grid up to {top}x{top} reaches it")
                ratio = f", ratio {a / g[0]:.2f}" if (a and g) else ""
                rows.append(dict(
                    name=f"adaptive.{name}.{noise}.{1e3 * tol:g}mm", unit="probes",
                    value=float(a) if a is not None else float("nan"),
                    target=("-" if factor is None else
                            f"<= {factor:g} x best grid ({factor * g[0]:g})" if g else
                            "reach it"),
                    passed=passed,
                    note=(f"adaptive {reached(a, budget)}"
                          f" ({'1 run' if noise == 'exact' else f'mean of {len(seeds)} seeds'})"
                          f"; {grid_note}{ratio}{stop_note}")))
    rows.append(dict(name="adaptive.cases_meeting_their_target", value=float(hits),
                     unit=f"of {cases}", target=f"{cases}", passed=hits == cases,
                     note=f"local surfaces <= 0.5 x, uniform <= 1 x the best grid; surfaces x "
                          f"noise x tolerance; {time.perf_counter() - t_start:.0f} s wall "
                          "(noisy timing: shared machine)"))
    rows.extend(planning_time_rows())
    if plot_path:
        plot(figure_runs, plot_path, shapes)
    return rows


def planning_time_rows(n_side: int = 10, repeats: int = 5) -> list[dict]:
    """CPU time of one planning step at n_side^2 contacts (a grid over ``corner_bump``):
    hyperparameters kept (the common step) and with a search (every ``refit_every`` contacts
    or on a surprising one)."""
    surf = truth_surfaces.get_surface("corner_bump")
    x0, y0, x1, y1 = surf.region
    contacts = [Contact(0, k, *truth_contact(surf, x, y))
                for k, (x, y) in enumerate(itertools.product(np.linspace(x0, x1, n_side),
                                                             np.linspace(y0, y1, n_side)))]
    pl = AdaptivePlanner(surf.region, 10 * n_side * n_side, 0.0, (2, 2))
    issued = [tuple(c.p_W[:2]) for c in contacts]
    first = pl.decide(contacts, issued, refit_at=None)
    kept, searched = [], []
    for _ in range(repeats):
        t0 = time.process_time()
        d = pl.decide(contacts, issued, warm_start=first.gp.hyper, refit_at=len(contacts))
        kept.append(time.process_time() - t0)
        assert not d.refit
        t0 = time.process_time()
        pl.decide(contacts, issued, warm_start=first.gp.hyper, refit_at=None)
        searched.append(time.process_time() - t0)
    n = len(contacts)
    return [dict(name=f"adaptive.planning_ms.{n}_contacts", value=1e3 * float(np.median(kept)),
                 unit="ms CPU", target="<= 50", passed=float(np.median(kept)) <= 0.05,
                 note="one planning step with the hyperparameters kept (median of "
                      f"{repeats}); with a hyperparameter search "
                      f"{1e3 * float(np.median(searched)):.0f} ms, every "
                      f"{pl.config.refit_every} contacts or on a surprising contact")]


def plot(runs: dict, path: str, shapes) -> None:
    """Where the probes went (exact contacts): truth height map, adaptive probes numbered in
    visiting order, seed grid as squares; one panel per surface (at most 4)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in ("convex_peak", "many_bumps", "waves", "ycb_mustard_bottle") if n in runs]
    names = names or list(runs)[:4]
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.4), squeeze=False)
    for ax, name in zip(axes[0], names):
        surf = truth_surfaces.get_surface(name)
        x0, y0, x1, y1 = surf.region
        X, Y = np.meshgrid(np.linspace(x0, x1, 120), np.linspace(y0, y1, 120))
        im = ax.pcolormesh(1e3 * X, 1e3 * Y, 1e3 * surf.height(X, Y), shading="auto",
                           cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.8, label="truth z_W [mm]")
        t = 1e3 * np.array(runs[name])
        n_seed = SEED_GRID[0] * SEED_GRID[1]
        ax.plot(t[:, 0], t[:, 1], "-", color="white", lw=0.5, alpha=0.35)
        ax.scatter(t[:n_seed, 0], t[:n_seed, 1], marker="s", s=60, c="red", label="seed")
        ax.scatter(t[n_seed:, 0], t[n_seed:, 1], marker="o", s=40, c=np.arange(len(t) - n_seed),
                   cmap="autumn", edgecolors="k", label="adaptive (order: red to yellow)")
        for i, (x, y) in enumerate(t):
            ax.annotate(str(i + 1), (x, y), fontsize=6, color="white", xytext=(3, 3),
                        textcoords="offset points")
        ax.set_title(f"{name}: {len(t)} probes ({n_seed} seed)", fontsize=10)
        ax.set_xlabel("x_W [mm]")
        ax.set_ylabel("y_W [mm]")
        ax.set_aspect("equal")
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.suptitle("Where the adaptive planner probed (exact contacts; numbers: visiting order)",
                 fontsize=11)
    fig.tight_layout()
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=d)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--plot", default=None, help="write the probe-placement figure (PNG) here")
    a = ap.parse_args(argv)
    for r in run(a.quick, a.plot):
        ok = "PASS" if r["passed"] else "MISS"
        print(f"{ok}  {r['name']:<44} {r['value']:>6g} {r['unit']:<7} target {r['target']}"
              f"  | {r['note']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
