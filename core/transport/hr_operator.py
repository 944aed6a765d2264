"""The hierarchical transport as an operator: the links' push-pull product with a radiosity,
in the interface the solve takes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix

from .hierarchy import Tree

CHANNELS = 7  # 0: a plane node's own cosine; 1 + 2 a + s: max(+-n_a, 0)


@dataclass
class HierarchicalOperator:
    """The leaf transport operator ``K`` (power gathered per patch), from links.

    ``op.power(B)`` is ``K B`` (``(m, c) -> (m, c)``, in watts per patch), ``op @ B`` is the
    irradiance ``K B / area`` and ``op.sum(axis=1)`` the row sums of the implied ``F`` (the
    duck type :func:`core.transport.solve.solve` and :func:`core.transport.solve.energy_balance`
    use in place of a
    dense matrix). ``area`` is the patches' (visible) area.
    """

    tree: Tree
    area: np.ndarray
    basis: np.ndarray  # (m, 7) per patch, in leaf order: A_j [1, max(+-n_ja, 0)]
    rec: np.ndarray
    src: np.ndarray
    g: np.ndarray
    rch: np.ndarray
    rco: np.ndarray
    sch: np.ndarray
    sco: np.ndarray
    exact: object  # scipy.sparse symmetric (m, m): A_i F_ij V_ij of the near-field leaf pairs
    stats: dict = field(default_factory=dict)
    _links: object = None
    _has_links: bool = False

    @property
    def shape(self):
        m = len(self.area)
        return (m, m)

    @property
    def nbytes(self) -> int:
        return int(self.basis.nbytes + sum(
            x.data.nbytes + x.indices.nbytes + x.indptr.nbytes for x in (self.exact, self.links)))

    @property
    def links(self):
        """The node links as one sparse matrix from source channels (``node * 7 + ch``) to
        receiver channels: ``rco g sco`` per pair of terms (one entry for two plane nodes)."""
        if self._links is None:
            K = len(self.tree)
            idx = np.int32 if K * CHANNELS < 2**31 else np.int64
            # one entry per nonzero pair of terms, written into arrays of their final size
            # (lists and a concatenation would hold every entry twice more)
            terms = [(a, b) for a in range(3) for b in range(3)]
            live = [(self.rco[:, a] != 0) & (self.g != 0) & (self.sco[:, b] != 0)
                    for a, b in terms]
            n = sum(int(x.sum()) for x in live)
            rows, cols, vals = np.empty(n, idx), np.empty(n, idx), np.empty(n)
            at = 0
            for (a, b), x in zip(terms, live, strict=True):
                nz = np.flatnonzero(x)
                e = at + len(nz)
                rows[at:e] = self.rec[nz].astype(idx) * CHANNELS + self.rch[nz, a]
                cols[at:e] = self.src[nz].astype(idx) * CHANNELS + self.sch[nz, b]
                vals[at:e] = self.rco[nz, a].astype(np.float64) * self.g[nz] * self.sco[nz, b]
                at = e
            del live
            self._links = coo_matrix((vals, (rows, cols)),
                                     shape=(K * CHANNELS, K * CHANNELS)).tocsr()
            del rows, cols, vals
            # the per-link arrays are not needed any more
            self.rec = self.src = self.rch = self.sch = np.zeros(0, np.int32)
            self.rco = self.sco = np.zeros((0, 3), np.float32)
            self.g = np.zeros(0)
            self._has_links = True
            self.stats["bytes"] = self.nbytes
        return self._links

    def power(self, B: np.ndarray) -> np.ndarray:
        B = np.asarray(B, dtype=np.float64)
        one = B.ndim == 1
        if one:
            B = B[:, None]
        t = self.tree
        m, c = B.shape
        K = len(t)
        out = np.asarray(self.exact @ B).reshape(m, c)
        if self._has_links or len(self.rec):
            # pull: per node and channel, sum of A_j B_j basis_j over its patches
            leaf = self.basis[:, :, None] * B[t.order][:, None, :]  # (m, 7, c)
            cs = np.zeros((m + 1, CHANNELS, c))
            np.cumsum(leaf, axis=0, out=cs[1:])
            del leaf
            node = cs[t.end] - cs[t.start]  # (K, 7, c)
            del cs
            # the links: one sparse product from the sources' channels to the receivers'
            R = self.links @ node.reshape(K * CHANNELS, c)
            R = R.reshape(K, CHANNELS, c)
            D = np.zeros((m + 1, CHANNELS * c))
            Rf = R.reshape(K, CHANNELS * c)
            for col in range(CHANNELS * c):
                D[:, col] = (np.bincount(t.start, weights=Rf[:, col], minlength=m + 1)
                             - np.bincount(t.end, weights=Rf[:, col], minlength=m + 1))
            acc = np.cumsum(D[:m], axis=0).reshape(m, CHANNELS, c)
            leaf_power = np.einsum("lk,lkc->lc", self.basis, acc)
            out[t.order] += leaf_power
        return out[:, 0] if one else out

    def __matmul__(self, B):
        B = np.asarray(B, dtype=np.float64)
        P = self.power(B)
        inv = np.divide(1.0, self.area, out=np.zeros_like(self.area), where=self.area > 0)
        return P * (inv if P.ndim == 1 else inv[:, None])

    def sum(self, axis=1):
        if axis != 1:
            raise ValueError("only row sums")
        return self @ np.ones(len(self.area))
