"""The per-vertex std and support of an estimate's mesh (surface.ply's ``std_m`` and
``support``), for ``palpate simulate``, ``deploy`` and ``estimate``: in a module of its own so
that ``palpate estimate`` does not import the survey's metrics, their plots and Drake's
diagrams for it (frame W, metres)."""

from __future__ import annotations

import numpy as np

from palpate.systems.contact_quality import honest_std, support_mask
from palpate.systems.surface_estimator import estimate_from_arrays


def mesh_std_support(estimate, vertices, p_W, quality, drops, *, method: str = "gp",
                     n_W=None):
    """Per-vertex (std_m, support) of a mesh of the estimate (W, metres): the honest std
    (:func:`~palpate.systems.contact_quality.honest_std`; a method without a std takes it from
    the GP on the same contacts and qualities) and 1 where supported, else 0."""
    v = np.asarray(vertices, float).reshape(-1, 3)
    sup = support_mask(v[:, 0], v[:, 1], p_W, quality, drop_xy=drops)
    source = estimate
    if not hasattr(source, "std"):
        n0 = np.zeros(len(p_W), int)
        source = estimate_from_arrays(p_W, n_W, n0, n0, method="gp", quality=quality)
    std = honest_std(source, v[:, 0], v[:, 1], support=sup)
    return np.asarray(std, float), sup.astype(float)
