"""Lenslet arrangement analysis (Supplementary Eqs. 9-10).

Refocusing by a shear s moves lenslet i's data by ``s * u_i`` bins; an image shift by
dy moves it by ``dy * tan(theta_i)`` (resampled bins, Eq. 8). Where ``tan(theta) ~ m1 u``
(Eq. 9) every plane is only shifted, so the reconstruction is automatically all in focus
(the depth-of-field version); with ``m1 ~ 0`` the defocus error is largest and depth
retrieval best (the depth-sense version). Fit ``tan(theta) = m0 + m1 u + m2 u^2`` (Eq. 10;
m0 is kept so that m1 is not biased by a set whose centre lenslet is not at 0 deg).

Angles are the authors' ``Angle`` (deg), mapped by ``theta = Angle - 90``.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from ..geometry import author_angle_to_theta

#: |m1| at or above this fraction of the largest |m1| any order of the same angles
#: reaches makes a set depth-of-field; below it the set is depth-sense.
DOF_FRACTION = 0.5
MAX_SEARCH = 9  # 9! = 362,880 orders, searched in one vectorised pass


def _check(angles, positions) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(angles, dtype=np.float64).reshape(-1)
    if a.size < 3:
        raise ValueError(f"a lenslet set needs at least 3 angles to fit m1 and m2, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"lenslet angles must be finite, got {a.tolist()}")
    theta = np.deg2rad([author_angle_to_theta(v) for v in a])
    if np.any(np.abs(np.cos(theta)) < 1e-3):
        bad = a[np.abs(np.cos(theta)) < 1e-3].tolist()
        raise ValueError(f"lenslet angle(s) {bad} (authors' convention) give theta = +-90 deg: "
                         "tan(theta) is infinite")
    u = (np.arange(a.size) - (a.size - 1) / 2 if positions is None
         else np.asarray(positions, dtype=np.float64).reshape(-1))
    if u.shape != a.shape or not np.all(np.isfinite(u)):
        raise ValueError(f"lenslet positions must be {a.size} finite numbers, got {np.asarray(positions).tolist()}")
    if np.ptp(u) == 0:
        raise ValueError("lenslet positions must not all be equal")
    return np.tan(theta), u


def taylor_fit(tan_theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Least-squares ``(m0, m1, m2)`` of ``tan(theta) = m0 + m1 u + m2 u^2`` for every
    row of ``tan_theta`` (..., V); returns (..., 3)."""
    basis = np.stack([np.ones_like(u), u, u * u], 1)              # (V, 3)
    return np.asarray(tan_theta) @ np.linalg.pinv(basis).T


def analyse(angles, positions=None, *, search: bool = False) -> dict:
    """Eq. 9-10 analysis of a lenslet set in sensor order.

    Args:
        angles: lenslet angles in the authors' convention (deg), in sensor order.
        positions: u_i (lenslet pitches), default the centred index ``i - (V-1)/2``.
        search: also search every order of the angles (up to :data:`MAX_SEARCH` lenslets)
            for the best depth-sense order (smallest |m1|) and the best DOF order (largest).

    Returns:
        a JSON-ready dict: ``m0, m1, m2``, ``m1_max`` (largest |m1| of any order: the
        sorted one), ``dof_fraction`` = |m1| / m1_max, ``kind`` ("dof" | "depth-sense"),
        ``residual`` (RMS of tan(theta) about the linear fit: the defocus error that is
        left for depth), and with ``search``: ``best_depth_sense_order``,
        ``best_dof_order`` (angle lists) with their ``m1``, and ``rank`` of this order
        among all orders by |m1| (0 = the most depth-sense).
    """
    tan, u = _check(angles, positions)
    a = np.asarray(angles, dtype=np.float64).reshape(-1)
    m0, m1, m2 = taylor_fit(tan, u)
    line = np.polyfit(u, tan, 1)
    residual = float(np.sqrt(np.mean((tan - np.polyval(line, u)) ** 2)))
    # rearrangement inequality: sum(u * tan) is largest with both sorted the same way
    m1_max = float(abs(taylor_fit(np.sort(tan)[np.argsort(np.argsort(u))], u)[1]))
    out = {"angles": a.tolist(), "positions": u.tolist(), "m0": float(m0), "m1": float(m1),
           "m2": float(m2), "m1_max": m1_max, "dof_fraction": float(abs(m1) / m1_max) if m1_max else 0.0,
           "residual": residual}
    out["kind"] = "dof" if out["dof_fraction"] >= DOF_FRACTION else "depth-sense"
    if search:
        out.update(search_orders(a, u))
    return out


def search_orders(angles, positions=None) -> dict:
    """Every order of ``angles`` over the lenslet positions, ranked by |m1| (Eq. 10).

    Returns ``best_depth_sense_order`` (smallest |m1|; ties: largest |m2|, then the
    first in lexicographic order), ``best_dof_order`` (largest |m1|), their m1 and m2,
    the number of orders searched and ``rank`` of the given order by |m1|."""
    a = np.asarray(angles, dtype=np.float64).reshape(-1)
    if a.size > MAX_SEARCH:
        raise ValueError(f"the permutation search covers up to {MAX_SEARCH} lenslets "
                         f"({math.factorial(MAX_SEARCH)} orders), got {a.size}")
    tan, u = _check(a, positions)
    perms = np.array(list(itertools.permutations(range(a.size))), dtype=np.int64)   # (P, V)
    coef = taylor_fit(tan[perms], u)                                                # (P, 3)
    am1 = np.round(np.abs(coef[:, 1]), 12)
    ds = int(np.lexsort((-np.round(np.abs(coef[:, 2]), 12), am1))[0])
    dof = int(np.argmax(am1))
    given = abs(taylor_fit(tan, u)[1])
    return {"orders_searched": int(len(perms)),
            "best_depth_sense_order": a[perms[ds]].tolist(),
            "best_depth_sense_m1": float(coef[ds, 1]), "best_depth_sense_m2": float(coef[ds, 2]),
            "best_dof_order": a[perms[dof]].tolist(),
            "best_dof_m1": float(coef[dof, 1]), "best_dof_m2": float(coef[dof, 2]),
            "rank": int(np.sum(am1 < round(float(given), 12) - 1e-12))}
