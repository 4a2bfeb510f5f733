"""Sparse rows and second-order cones collected as COO triplets while assembling, with
constant terms in the cones (``|G z + g| <= h·z + η``) and each row's unit.

Also the pattern caches the assemblers and backends share: plain dictionaries are not
safe when plans run in threads (Dask's threaded workers), so :class:`PatternCache`
takes a lock around every look-up and insertion.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass, fields
from typing import Any, Generic, TypeVar

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = [
    "Lin",
    "PatternCache",
    "RowBuilder",
    "copy_replace",
    "csc_from_triplets",
    "fill_norms",
    "matvec",
    "rmatvec",
    "sorted_csc",
    "summed_csc",
    "with_data",
]

T = TypeVar("T")


class PatternCache(Generic[T]):
    """A bounded mapping from layouts to the patterns built for them, safe in threads.

    The oldest layout is evicted first. A pattern is built outside the lock (two threads
    meeting a new layout may both build it; both results are the same), so a slow build
    never holds up the other threads' look-ups.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[Hashable, T] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable, build: Callable[[], T]) -> T:
        """The pattern of ``key``, built by ``build()`` the first time."""
        with self._lock:
            if key in self._items:
                return self._items[key]
        value = build()
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


def _copy_with_data(M: sp.csc_matrix, data: NDArray) -> sp.csc_matrix:
    """A matrix of ``M``'s class sharing its pattern (and what scipy knows of it: sorted,
    canonical), with ``data``; scipy's constructor would check the pattern again, which
    costs more than a small QP's solve."""
    new = object.__new__(type(M))
    new.__dict__.update(M.__dict__)
    new.data = data
    return new


def _checked_copy_with_data(M: sp.csc_matrix, data: NDArray) -> sp.csc_matrix:
    return type(M)((data, M.indices, M.indptr), shape=M.shape)


def _fast_copy_works() -> bool:
    """Whether this scipy's sparse matrices are plain attribute holders that
    :func:`_copy_with_data` may copy (else the checked constructor is used)."""
    try:
        M = sp.csc_matrix(np.array([[1.0, 0.0, 2.0], [0.0, 3.0, 0.0]]))
        new = _copy_with_data(M, np.array([4.0, 5.0, 6.0]))
        expected = np.array([[4.0, 0.0, 6.0], [0.0, 5.0, 0.0]])
        return (isinstance(new, sp.csc_matrix) and np.array_equal(new.toarray(), expected)
                and np.array_equal(new @ np.ones(3), expected.sum(axis=1))
                and np.array_equal(new.T.tocsc().toarray(), expected.T)
                and np.array_equal(M.data, [1.0, 3.0, 2.0]))
    except Exception:  # any change of scipy's internals: use its constructor
        return False


_WITH_DATA = _copy_with_data if _fast_copy_works() else _checked_copy_with_data


def with_data(M: sp.csc_matrix, data: NDArray[np.float64]) -> sp.csc_matrix:
    """A CSC (or CSR) matrix with ``M``'s pattern, shared and read only, and ``data``
    (one value per stored entry of ``M``)."""
    if data.shape != M.data.shape:
        raise ValueError(f"with_data: {data.shape} values for {M.data.shape} entries")
    return _WITH_DATA(M, data)


def _sorted_csc(data: NDArray, indices: NDArray, indptr: NDArray,
                shape: tuple[int, int]) -> sp.csc_matrix:
    """A CSC matrix of arrays known to be canonical (sorted row indices, no repeats),
    without scipy's check of them."""
    new = object.__new__(sp.csc_matrix)
    new.__dict__.update(maxprint=_BLANK.maxprint, _shape=shape, data=data, indices=indices,
                        indptr=indptr, _has_sorted_indices=True,
                        _has_canonical_format=True)
    return new


def _checked_sorted_csc(data: NDArray, indices: NDArray, indptr: NDArray,
                        shape: tuple[int, int]) -> sp.csc_matrix:
    return sp.csc_matrix((data, indices, indptr), shape=shape)


_BLANK = sp.csc_matrix((1, 1))


def _trusted_works() -> bool:
    """Whether :func:`_sorted_csc` gives this scipy a working matrix."""
    try:
        dense = np.array([[1.0, 0.0, 2.0], [0.0, 3.0, 0.0]])
        ref = sp.csc_matrix(dense)
        new = _sorted_csc(ref.data.copy(), ref.indices.copy(), ref.indptr.copy(), (2, 3))
        return (set(new.__dict__) >= set(ref.__dict__)
                and np.array_equal(new.toarray(), dense)
                and np.array_equal(new @ np.ones(3), dense.sum(axis=1))
                and np.array_equal(new.T.tocsc().toarray(), dense.T)
                and np.array_equal((new + new).toarray(), 2 * dense))
    except Exception:  # any change of scipy's internals: use its constructor
        return False


_SORTED_CSC = _sorted_csc if _trusted_works() else _checked_sorted_csc


def sorted_csc(data: NDArray, indices: NDArray, indptr: NDArray,
               shape: tuple[int, int]) -> sp.csc_matrix:
    """The CSC matrix ``(data, indices, indptr)`` of the given shape, whose arrays the
    caller built canonical (each column's row indices sorted, none repeated, one
    ``indptr`` entry per column and one more); scipy's checking constructor costs more
    than the selections and splits that build them."""
    return _SORTED_CSC(data, indices, indptr, shape)


_FIELDS: dict[type, tuple[str, ...]] = {}


def copy_replace(obj: T, **changes: Any) -> T:
    """:func:`dataclasses.replace` of a frozen dataclass without ``__post_init__`` or
    init-only fields, by copying its fields' values: the same object, in a fraction of
    the time (a re-planning tick copies a QP twice and a Solution once). Cached
    properties of ``obj`` are not copied."""
    cls = type(obj)
    names = _FIELDS.get(cls)
    if names is None:
        assert not hasattr(cls, "__post_init__"), cls
        names = _FIELDS[cls] = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    unknown = set(changes) - set(names)
    if unknown:
        raise TypeError(f"copy_replace: {cls.__name__} has no field {sorted(unknown)}")
    new = object.__new__(cls)
    state = obj.__dict__
    new.__dict__.update({name: state[name] for name in names})
    new.__dict__.update(changes)
    return new


def _pattern(M: sp.csc_matrix) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The column of each stored entry and the entries of each row of a CSC matrix, kept
    with its pattern (matrices made by :func:`with_data` share it: the same pattern has
    the same columns); recomputed when the matrix's index array is not the one they
    were computed from."""
    kept = M.__dict__.get("_formqp_pattern")
    if kept is None or kept[0] is not M.indices or kept[1] is not M.indptr:
        cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
        kept = (M.indices, M.indptr, cols, np.bincount(M.indices, minlength=M.shape[0]))
        M.__dict__["_formqp_pattern"] = kept
    return kept[2], kept[3]


def _columns(M: sp.csc_matrix) -> NDArray[np.intp]:
    return _pattern(M)[0]


def entry_columns(M: sp.csc_matrix) -> NDArray[np.intp]:
    """The column of each stored entry of a CSC matrix (computed once per pattern)."""
    return _pattern(M)[0]


def row_counts(M: sp.csc_matrix) -> NDArray[np.intp]:
    """The number of stored entries in each row of a CSC matrix (once per pattern)."""
    return _pattern(M)[1]


def matvec(M: sp.spmatrix, z: NDArray[np.float64]) -> NDArray[np.float64]:
    """``M @ z`` for a CSC matrix, by one gather and one sum (no scipy dispatch)."""
    if M.format != "csc":
        return np.asarray(M @ z)
    if not M.indices.size:
        return np.zeros(M.shape[0])
    return np.bincount(M.indices, weights=M.data * z[_columns(M)],
                       minlength=M.shape[0]).astype(float, copy=False)


def rmatvec(M: sp.spmatrix, y: NDArray[np.float64]) -> NDArray[np.float64]:
    """``M.T @ y`` for a CSC matrix, without building the transpose."""
    if M.format != "csc":
        return np.asarray(M.T @ y)
    if not M.indices.size:
        return np.zeros(M.shape[1])
    return np.bincount(_columns(M), weights=M.data * y[M.indices],
                       minlength=M.shape[1]).astype(float, copy=False)


def summed_csc(r: NDArray, c: NDArray, v: NDArray, shape: tuple[int, int]) -> sp.csc_matrix:
    """The CSC matrix of COO triplets, repeated entries added up in their order and
    explicit zeros kept (as scipy's COO conversion does), by one sort and one segmented
    sum: scipy's constructor checks and converts more than a step's rows need."""
    order = np.lexsort((r, c))
    rs, cs, vs = r[order], c[order], v[order]
    first = np.ones(rs.size, bool)
    first[1:] = (rs[1:] != rs[:-1]) | (cs[1:] != cs[:-1])
    starts = np.flatnonzero(first)
    data = np.add.reduceat(vs, starts) if vs.size else vs.astype(float)
    indptr = np.zeros(shape[1] + 1, dtype=np.int32)
    np.cumsum(np.bincount(cs[starts], minlength=shape[1]), out=indptr[1:])
    return sorted_csc(data.astype(float, copy=False), rs[starts].astype(np.int32), indptr,
                      shape)


#: CSC patterns of assembled matrices by layout (see :func:`csc_from_triplets`): a
#: matrix with the pattern, whose values are not used.
PATTERNS: PatternCache[sp.csc_matrix | None] = PatternCache(64)


def csc_from_triplets(r: NDArray, c: NDArray, v: NDArray, shape: tuple[int, int]
                      ) -> sp.csc_matrix:
    """The CSC matrix of COO triplets without explicit zeros. Its pattern (row indices,
    column pointers and the order of the entries) is computed once per layout, the
    same for every plan with the same K and constraint windows; a plan only gathers
    its values into it. Repeated entries add up."""
    keep = v != 0.0
    r, c, v = r[keep], c[keep], v[keep]

    def build() -> tuple[sp.csc_matrix, NDArray] | None:
        order = np.lexsort((r, c))
        rs, cs = r[order], c[order]
        if np.any((np.diff(rs) == 0) & (np.diff(cs) == 0)):
            return None  # repeated entries: no gather pattern
        indptr = np.zeros(shape[1] + 1, dtype=np.int32)
        np.cumsum(np.bincount(cs, minlength=shape[1]), out=indptr[1:])
        template = sp.csc_matrix((np.ones(order.size), rs.astype(np.int32), indptr),
                                 shape=shape)
        template.has_sorted_indices = True
        row_counts(template)  # kept with the pattern: every plan's copy shares them
        return template, order

    pattern = PATTERNS.get((shape, r.tobytes(), c.tobytes()), build)
    if pattern is None:
        return sp.csc_matrix((v, (r, c)), shape=shape)
    template, order = pattern
    return with_data(template, v[order])


def _spread(value: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``value`` broadcast to ``shape`` as a new float array (what ``np.broadcast_to(...)
    .copy()`` gives, without its Python-level cost, paid several times per row set)."""
    out = np.empty(shape)
    out[...] = value
    return out


@dataclass(frozen=True)
class Lin:
    """``p`` linear expressions of the unknowns: row r is ``Σ_j vals[r, j] z[cols[r, j]]``.

    The assemblers name quantities (a pose at a node, a rate on an interval) as such
    expressions; ``+``, ``-`` and scalar ``*`` combine them row by row.
    """

    cols: NDArray[np.int64]
    vals: NDArray[np.float64]

    @classmethod
    def of(cls, cols: Any, vals: Any = 1.0) -> Lin:
        """From columns of shape (p,) (one unknown a row) or (p, a), with ``vals``
        broadcast to them."""
        c = np.asarray(cols, dtype=np.int64)
        c = c[:, None] if c.ndim == 1 else c
        return cls(c, _spread(vals, c.shape))

    @classmethod
    def zero(cls, p: int) -> Lin:
        """``p`` expressions equal to 0."""
        return cls(np.zeros((p, 0), np.int64), np.zeros((p, 0)))

    @property
    def size(self) -> int:
        return int(self.cols.shape[0])

    def __add__(self, other: Lin) -> Lin:
        return Lin(np.concatenate([self.cols, other.cols], axis=1),
                   np.concatenate([self.vals, other.vals], axis=1))

    def __mul__(self, factor: float) -> Lin:
        return Lin(self.cols, self.vals * factor)

    __rmul__ = __mul__

    def __neg__(self) -> Lin:
        return self * -1.0

    def __sub__(self, other: Lin) -> Lin:
        return self + (-other)


class RowBuilder:
    """Linear rows and cones ``|(G₀ z + g₀, G₁ z + g₁)| <= H z + η`` as triplets.

    ``n`` is the number of unknowns so far: :meth:`norm_le` adds auxiliary unknowns
    after them for norms of three components.
    """

    def __init__(self, n: int = 0) -> None:
        self.rows: list[tuple[NDArray, ...]] = []
        self.cones: list[tuple[Any, ...]] = []
        self.m = self.p = 0
        self.n = n
        self._norms: list[NDArray[np.int64]] = [np.zeros((0, 2), np.int64)]

    def add(self, cols: NDArray, vals: NDArray | float, lower: NDArray | float,
            upper: NDArray | float, owner: int, unit: float = 1.0) -> None:
        """Rows ``lower[r] <= Σ_j vals[r, j] z[cols[r, j]] <= upper[r]`` (vals broadcast),
        whose value is ``unit`` times a quantity in the user's units (see
        :attr:`formqp.qp.assembly.QP.row_unit`)."""
        cols = np.asarray(cols)
        if cols.ndim < 2:
            cols = cols.reshape(1, -1)
        p, a = cols.shape
        if not p:
            return
        r = np.arange(self.m, self.m + p)
        if a != 1:
            r = r.repeat(a)
        self.rows.append((r, cols.ravel(), _spread(vals, cols.shape).ravel(),
                          _spread(lower, (p,)), _spread(upper, (p,)),
                          np.full(p, owner), _spread(float(unit), (p,))))
        self.m += cols.shape[0]

    def bound(self, expr: Lin, lower: NDArray | float, upper: NDArray | float, owner: int,
              unit: float = 1.0) -> None:
        """Rows ``lower <= expr <= upper``."""
        self.add(expr.cols, expr.vals, lower, upper, owner, unit)

    def fix(self, cols: NDArray, values: NDArray, owner: int) -> None:
        """Equalities ``z[cols] = values``."""
        values = np.asarray(values, float).ravel()
        self.add(np.asarray(cols, dtype=np.int64).reshape(-1, 1), 1.0, values, values, owner)

    def add_cones(self, g: list[tuple[NDArray, NDArray, NDArray]],
                  h: tuple[NDArray, NDArray], eta: NDArray, owner: int,
                  unit: float = 1.0) -> None:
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
                          _spread(vals, cols.shape).ravel(),
                          gr, _spread(const, (p,))))
        hc = np.asarray(h[0]).reshape(p, -1)
        hr = np.repeat(self.p + np.arange(p), hc.shape[1])
        self.cones.append((parts, hr, hc.ravel(), _spread(h[1], hc.shape).ravel(),
                           eta, np.full(p, owner), np.full(p, unit)))
        self.p += p

    def norm_le(self, axes: list[Lin], bounds: list[tuple[Lin, NDArray]], owner: int,
                unit: float = 1.0) -> None:
        """``|(axes)| <= expr + η`` for each ``(expr, η)`` of ``bounds``, row by row, with
        two or three axes. Three become nested 2-D cones, ``|(x, y)| <= s`` once and
        ``|(s, z)| <= expr + η`` per bound, with a new unknown s per row (exact)."""
        def rows(parts: list[Lin]) -> list[tuple[NDArray, NDArray, NDArray]]:
            return [(e.cols, e.vals, np.zeros(e.size)) for e in parts]

        if len(axes) == 2:
            for expr, eta in bounds:
                self.add_cones(rows(axes), (expr.cols, expr.vals), eta, owner, unit)
            return
        p = axes[0].size
        if not p:
            return
        aux = self.n + np.arange(p)
        self.n += p
        self._norms.append(np.stack([aux, self.p + np.arange(p)], axis=1))
        self.add_cones(rows(axes[:2]), (aux[:, None], np.ones(1)), np.zeros(p), owner, unit)
        for expr, eta in bounds:
            self.add_cones(rows([Lin.of(aux), axes[2]]), (expr.cols, expr.vals), eta, owner,
                           unit)

    def norm_columns(self) -> NDArray[np.int64]:
        """``(column, cone)`` of each auxiliary of :meth:`norm_le`: the unknown in that
        column bounds the norm of that cone's two rows."""
        return np.concatenate(self._norms)

    def matrices(self, n: int | None = None) -> dict[str, Any]:
        """The QP fields ``A, l, u, row_owner, row_unit, G, g, H, eta, cone_owner,
        cone_unit`` with ``n`` columns (default: the unknowns so far)."""
        n = self.n if n is None else n
        r, c, v, lower, upper, owner, unit = (np.concatenate(x)
                                              for x in zip(*self.rows, strict=True))
        out: dict[str, Any] = {
            "A": csc_from_triplets(r, c, v, (self.m, n)), "l": lower, "u": upper,
            "row_owner": owner, "row_unit": unit}
        g = np.zeros(2 * self.p)
        gr: list[NDArray] = [np.zeros(0, np.int64)]
        gc: list[NDArray] = [np.zeros(0, np.int64)]
        gv: list[NDArray] = [np.zeros(0)]
        hr: list[NDArray] = [np.zeros(0, np.int64)]
        hc: list[NDArray] = [np.zeros(0, np.int64)]
        hv: list[NDArray] = [np.zeros(0)]
        eta: list[NDArray] = [np.zeros(0)]
        cone_owner: list[NDArray] = [np.zeros(0, dtype=np.int64)]
        cone_unit: list[NDArray] = [np.zeros(0)]
        for parts, hrow, hcol, hval, e, o, u in self.cones:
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
            cone_unit.append(u)

        def mat(rows: list[NDArray], cols: list[NDArray], vals: list[NDArray],
                m: int) -> sp.csc_matrix:
            return csc_from_triplets(np.concatenate(rows), np.concatenate(cols),
                                     np.concatenate(vals), (m, n))

        out.update(G=mat(gr, gc, gv, 2 * self.p), g=g, H=mat(hr, hc, hv, self.p),
                   eta=np.concatenate(eta), cone_owner=np.concatenate(cone_owner),
                   cone_unit=np.concatenate(cone_unit))
        return out


def fill_norms(z: NDArray[np.float64], norms: NDArray[np.int64], G: sp.csc_matrix,
               g: NDArray[np.float64]) -> None:
    """Set the auxiliaries of :meth:`RowBuilder.norm_le` in ``z`` to their tight values:
    each to the norm of the two rows of its cone (which do not involve it)."""
    if not norms.size:
        return
    z[norms[:, 0]] = 0.0
    inner = (G @ z + g).reshape(-1, 2)
    z[norms[:, 0]] = np.linalg.norm(inner[norms[:, 1]], axis=1)
