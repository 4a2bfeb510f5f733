"""Sparse rows and 3-D second-order cones collected as COO triplets while assembling,
with constant terms in the cones (``|G z + g| <= h·z + η``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["RowBuilder"]


class RowBuilder:
    """Linear rows and 3-D cones ``|(G₀ z + g₀, G₁ z + g₁)| <= H z + η`` as triplets."""

    def __init__(self) -> None:
        self.rows: list[tuple[NDArray, ...]] = []
        self.cones: list[tuple[Any, ...]] = []
        self.m = self.p = 0

    def add(self, cols: NDArray, vals: NDArray, lower: NDArray, upper: NDArray,
            owner: int) -> None:
        """Rows ``lower[r] <= Σ_j vals[r, j] z[cols[r, j]] <= upper[r]`` (vals broadcast)."""
        cols = np.atleast_2d(cols)
        if not cols.shape[0]:
            return
        vals = np.broadcast_to(vals, cols.shape)
        r = self.m + np.repeat(np.arange(cols.shape[0]), cols.shape[1])
        self.rows.append((r, cols.ravel(), vals.ravel(),
                          np.broadcast_to(lower, cols.shape[:1]).astype(float),
                          np.broadcast_to(upper, cols.shape[:1]).astype(float),
                          np.full(cols.shape[0], owner)))
        self.m += cols.shape[0]

    def fix(self, cols: NDArray, values: NDArray, owner: int) -> None:
        """Equalities ``z[cols] = values``."""
        values = np.asarray(values, float).ravel()
        self.add(np.asarray(cols).reshape(-1, 1), np.ones(1), values, values, owner)

    def add_cones(self, g: list[tuple[NDArray, NDArray, NDArray]],
                  h: tuple[NDArray, NDArray], eta: NDArray, owner: int) -> None:
        """p cones; ``g`` holds two ``(cols (p, a), vals (p, a), const (p,))`` rows,
        ``h = (cols (p, b), vals (p, b))``."""
        eta = np.asarray(eta, float)
        p = eta.size
        if not p:
            return
        parts = []
        for row, (cols, vals, const) in enumerate(g):
            cols = np.asarray(cols).reshape(p, -1)
            gr = 2 * (self.p + np.arange(p)) + row
            parts.append((np.repeat(gr, cols.shape[1]), cols.ravel(),
                          np.broadcast_to(vals, cols.shape).ravel(),
                          gr, np.broadcast_to(const, (p,)).astype(float)))
        hc = np.asarray(h[0]).reshape(p, -1)
        hr = np.repeat(self.p + np.arange(p), hc.shape[1])
        self.cones.append((parts, hr, hc.ravel(), np.broadcast_to(h[1], hc.shape).ravel(),
                           eta, np.full(p, owner)))
        self.p += p

    def matrices(self, n: int) -> dict[str, NDArray | sp.csc_matrix]:
        r, c, v, lower, upper, owner = (np.concatenate(x) for x in zip(*self.rows, strict=True))
        out: dict[str, NDArray | sp.csc_matrix] = {
            "A": sp.csc_matrix((v, (r, c)), shape=(self.m, n)), "l": lower, "u": upper,
            "row_owner": owner}
        g = np.zeros(2 * self.p)
        gr: list[NDArray] = []
        gc: list[NDArray] = []
        gv: list[NDArray] = []
        hr: list[NDArray] = []
        hc: list[NDArray] = []
        hv: list[NDArray] = []
        eta: list[NDArray] = [np.zeros(0)]
        cone_owner: list[NDArray] = [np.zeros(0, dtype=np.int64)]
        for parts, hrow, hcol, hval, e, o in self.cones:
            for rows, cols, vals, crow, const in parts:
                gr.append(rows)
                gc.append(cols)
                gv.append(vals)
                g[crow] = const
            hr.append(hrow)
            hc.append(hcol)
            hv.append(hval)
            eta.append(e)
            cone_owner.append(o)

        def mat(rows: list[NDArray], cols: list[NDArray], vals: list[NDArray],
                m: int) -> sp.csc_matrix:
            if not rows:
                return sp.csc_matrix((m, n))
            M = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                      np.concatenate(cols))), shape=(m, n))
            M.eliminate_zeros()
            return M

        out.update(G=mat(gr, gc, gv, 2 * self.p), g=g, H=mat(hr, hc, hv, self.p),
                   eta=np.concatenate(eta), cone_owner=np.concatenate(cone_owner))
        return out
