"""A contact recorded by a probe: the datum every surface estimator consumes.

Frames (monogram notation): W is the arm's ``base_link`` frame (x forward, z up), metres.
Thesis section 4.1: contact i has a position o_i, an outward unit normal n_i and tangents
(u_i, v_i); ``line`` and ``index`` place it in the survey (lines of points, thesis chapter 5).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Contact:
    """One probe's contact.

    Attributes:
        line: survey line number (0-based).
        index: position of the probe along its line (0-based).
        p_W: contact position, the point where the pad face touches the surface, in W [m], (3,).
        n_W: outward unit surface normal in W, (3,).
        t: simulation or wall time of the record [s] (NaN when unknown).
        settle_s: how long the pad dwelt until it settled [s] (NaN when unknown).
        quality: how good the contact is, one of
            :data:`palpate.systems.contact_quality.QUALITIES` ("ok", "edge", "bridged",
            "tainted"); the probe controller records "tainted" after a safety event of the
            probe and "ok" otherwise, and the survey's outputs classify the rest.
    """

    line: int
    index: int
    p_W: np.ndarray
    n_W: np.ndarray
    t: float = float("nan")
    settle_s: float = float("nan")
    quality: str = "ok"

    def __post_init__(self):
        p = np.asarray(self.p_W, dtype=float).reshape(3)
        n = np.asarray(self.n_W, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"Contact(line={self.line}, index={self.index}): p_W={p} is not "
                             "finite")
        norm = np.linalg.norm(n)
        if not np.isfinite(norm) or abs(norm - 1.0) > 1e-6:
            raise ValueError(
                f"Contact(line={self.line}, index={self.index}): n_W={n} has norm {norm:.6g}, "
                "not 1; pass a unit normal")
        p.setflags(write=False)
        n.setflags(write=False)
        object.__setattr__(self, "p_W", p)
        object.__setattr__(self, "n_W", n)
