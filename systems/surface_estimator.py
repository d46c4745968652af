"""Surface estimation from contacts: the public entry point and the Drake LeafSystem.

Frames: contacts and every estimate are in W (the arm's ``base_link``, x forward, z up), metres.

Methods (``METHODS``):

- ``thesis-<rule>``: the thesis's biquadratic Bezier patches (thesis 4.2-4.3, chapter 5) with the
  guarded control points (:mod:`palpate.systems.control_points`) and mid control point rule
  ``m1``..``m4`` (the thesis's list, 4.3) or ``highest`` (its choice: highest along z_W);
- ``thesis-literal-<rule>``: the same without the guard (the literal construction, benchmark
  reference);
- ``gp``: the normal-aware Gaussian process (:mod:`palpate.systems.gp_surface`), beyond the thesis.

Every estimate answers ``height(x, y)``, ``height_upper(x, y)`` (conservative mode),
``normal_at(x, y)``, ``mesh(n)`` and ``to_json()``; the GP also ``std(x, y)``; the patches also
``point(patch, u, v)`` and ``normal(patch, u, v)``.

:class:`SurfaceEstimator` wraps :func:`estimate_surface` for a Diagram: input ``contacts`` (the
tuple of :class:`~palpate.systems.contact.Contact` recorded so far, as the probe controller
outputs it), output ``surface_estimate`` (the current estimate object, or None while too few
contacts have arrived).
"""

from __future__ import annotations

from typing import Sequence, Union

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from palpate.systems.bezier import BezierSurface, fit_bezier_surface
from palpate.systems.contact import Contact
from palpate.systems.contact_quality import quality_noise
from palpate.systems.estimation_methods import DEFAULT_METHOD, METHODS, parse_method  # noqa: F401
from palpate.systems.gp_kernel import GPHyper
from palpate.systems.gp_local import fit_surface_gp
from palpate.systems.gp_surface import GPSurface, GPTracker, RefitPolicy

SurfaceEstimate = Union[BezierSurface, GPSurface]


def contacts_to_arrays(contacts: Sequence[Contact]):
    """(p_W (N, 3) [m], n_W (N, 3), lines (N,), indices (N,)) from a sequence of contacts."""
    n = len(contacts)
    p = np.array([c.p_W for c in contacts], dtype=float).reshape(n, 3)
    nn = np.array([c.n_W for c in contacts], dtype=float).reshape(n, 3)
    lines = np.array([c.line for c in contacts], dtype=int)
    idx = np.array([c.index for c in contacts], dtype=int)
    return p, nn, lines, idx


def estimate_from_arrays(p_W, n_W, lines, indices, *, method: str = DEFAULT_METHOD,
                         warm_start: GPHyper | None = None, plane: str = "mean",
                         quality=None) -> SurfaceEstimate:
    """Fit ``method`` to contacts given as arrays (W, metres; outward unit normals).
    ``plane``: the GP's prior-mean plane (gp_surface.plane_mean; "median" for the clustered
    probes of an adaptive survey). ``quality`` (N,) of
    :data:`~palpate.systems.contact_quality.QUALITIES` (None: all ``ok``): ``tainted``
    contacts are left out; the GP takes ``edge`` and ``bridged`` ones with the extra noise of
    :func:`~palpate.systems.contact_quality.quality_noise` (the patches take them as they are)."""
    family, guard, rule = parse_method(method)
    p_W = np.asarray(p_W, float).reshape(-1, 3)
    n_W = np.asarray(n_W, float).reshape(-1, 3)
    extra = None
    if quality is not None:
        keep, extra = quality_noise(quality)
        if keep.sum() >= minimum_contacts(method):
            p_W, n_W, extra = p_W[keep], n_W[keep], extra[keep]
            lines, indices = np.asarray(lines)[keep], np.asarray(indices)[keep]
        if not np.any(extra > 0):
            extra = None
    if family == "gp":
        return fit_surface_gp(p_W, n_W, warm_start=warm_start, plane=plane, extra_var=extra)
    return fit_bezier_surface(p_W, n_W, lines, indices, middle=rule, guard=guard)


def estimate_surface(contacts: Sequence[Contact], *, method: str = DEFAULT_METHOD,
                     warm_start: GPHyper | None = None) -> SurfaceEstimate:
    """Fit ``method`` (one of ``METHODS``) to a sequence of contacts; see the module docstring."""
    return estimate_from_arrays(*contacts_to_arrays(contacts), method=method,
                                warm_start=warm_start)


def minimum_contacts(method: str) -> int:
    """Fewest contacts the method needs: 2 for the GP, 4 (one patch) for the thesis patches."""
    return 2 if parse_method(method)[0] == "gp" else 4


def _contact_key(c: Contact):
    return (c.line, c.index, c.p_W.tobytes(), c.n_W.tobytes())


class _Memo:
    """What the SurfaceEstimator's cache entry holds: the contact keys the estimate is for, the
    estimate, the GP tracker (GP method) and the number of fits so far."""

    def __init__(self):
        self.key: tuple = ()
        self.estimate = None
        self.tracker: GPTracker | None = None
        self.fits = 0


class SurfaceEstimator(LeafSystem):
    """Drake shell over :func:`estimate_surface` and, for the GP, :class:`GPTracker`.

    Input ``contacts`` (abstract): tuple of :class:`Contact` recorded so far, in W.
    Output ``surface_estimate`` (abstract): the estimate object for that tuple (see the module
    docstring), or None while there are fewer than :func:`minimum_contacts` contacts or no patch
    can be formed yet.

    The estimator's memory lives in the Context: a cache entry (``estimate_memo``) that depends
    on the input port only and whose value is a function of the contact tuple alone (not of when
    or how often the output was evaluated). For the GP that function is the fold of
    :class:`GPTracker` over the tuple one contact at a time: each contact extends the Cholesky
    factor and the hyperparameters are searched again where
    :class:`~palpate.systems.gp_surface.RefitPolicy` asks after that contact. The entry keeps
    the last tuple's keys and tracker only as a memo: a tuple that extends them continues the
    fold from there (a survey: one factor extension per new contact), any other is folded from
    the start; both give the same estimate (tests/test_surface_estimator.py). The thesis
    patches are fitted to the tuple directly. ``fit_count(context)`` counts the estimates
    computed in the context (a diagnostic of the memo, no output depends on it);
    ``searches(context)`` the GP's hyperparameter searches behind the current estimate.
    """

    def __init__(self, *, method: str = DEFAULT_METHOD, policy: RefitPolicy = RefitPolicy(),
                 plane: str = "mean"):
        super().__init__()
        parse_method(method)
        self.method = method
        self.policy = policy
        self.plane = plane
        self._contacts_port = self.DeclareAbstractInputPort(
            "contacts", AbstractValue.Make(tuple()))
        self._memo_entry = self.DeclareCacheEntry(
            "estimate_memo", ValueProducer(allocate=lambda: AbstractValue.Make(_Memo()),
                                           calc=self._calc_memo),
            prerequisites_of_calc={self.input_port_ticket(self._contacts_port.get_index())})
        self.DeclareAbstractOutputPort(
            "surface_estimate", lambda: AbstractValue.Make(None), self._calc_estimate,
            prerequisites_of_calc={self._memo_entry.ticket()})

    def _calc_memo(self, context, value):
        # A function of the contact tuple: the previous content is reused only where it is the
        # fold of a prefix of the tuple (then the fold continues from it, with the same result).
        memo = value.get_mutable_value()
        # A tainted contact (recorded after a safety event of its probe) never enters the
        # estimate, online either (the predictive approach and the adaptive planner use it).
        contacts = tuple(c for c in self._contacts_port.Eval(context)
                         if getattr(c, "quality", "ok") != "tainted")
        key = tuple(_contact_key(c) for c in contacts)
        if key == memo.key:
            return
        grows = len(key) > len(memo.key) and key[:len(memo.key)] == memo.key
        family = parse_method(self.method)[0]
        if len(contacts) < minimum_contacts(self.method):
            memo.estimate, memo.tracker = None, None
        elif family == "gp":
            if not grows or memo.tracker is None:
                memo.tracker = GPTracker(self.policy, plane=self.plane)
            p, n, _, _ = contacts_to_arrays(contacts[len(memo.tracker):])
            for k in range(len(p)):  # one at a time: where RefitPolicy searches follows the tuple
                memo.estimate = memo.tracker.extend(p[k:k + 1], n[k:k + 1])
            memo.fits += 1
        else:
            estimate = estimate_surface(contacts, method=self.method)
            memo.fits += 1
            memo.estimate = None if len(estimate) == 0 else estimate
        memo.key = key

    def _calc_estimate(self, context, output):
        output.set_value(self._memo_entry.Eval(context).estimate)

    def fit_count(self, context) -> int:
        """Estimates computed in this context so far."""
        return self._memo_entry.Eval(context).fits

    def searches(self, context) -> int:
        """GP hyperparameter searches in this context so far (0 for the thesis patches)."""
        tracker = self._memo_entry.Eval(context).tracker
        return 0 if tracker is None else tracker.searches
