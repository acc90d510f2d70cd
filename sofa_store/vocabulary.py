"""Vocabulary tree: hierarchical k-means on descriptors (paper §3.3.1 and §4).

depth levels, branching K = ceil(k ** (1/depth)), k = t_k * w. Node j at level l (0-based
levels, level 0 = the K children of the root) has flat index parent * K + child, so a leaf id
is the base-K number of its path; absent nodes (a group with fewer than K points gets fewer
children) are marked invalid and never chosen. A leaf is a visual word candidate.

Building uses Lloyd's k-means on each node's points (subsampled to ``train_max`` for training,
then every point assigned to the nearest final centroid), with random distinct initial centres
drawn from a seeded generator: deterministic for the same input in the same order. Small
groups (the last level, ~k/K^(depth-1) points each) are solved in batches of similar size with
padding, so that the thousands of tiny k-means problems cost a few large array operations.
Distances are Euclidean on the uint8 RootSIFT values as float32. The descriptors stay uint8
through the build (a float32 copy of every descriptor was 4x their size, the build's largest
array at 2,000 photos): each training sample, group and assignment block is converted when used;
the last level's centroids are rounded to uint8 as they are made (a float32 array of every leaf
centroid was the second largest).
"""

from __future__ import annotations

import io
import math
import struct
import zipfile
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from sofa_store.npy_lock import NPY_LOCK
from sofa_store.threads import ordered_map

_CHUNK_ELEMS = 24_000_000  # float32 elements per temporary distance/gather block (~96 MB)


def branching(n_features: int, t_k: float, depth: int) -> int:
    """K = ceil((t_k * w) ** (1/depth)), at least 2."""
    k = max(2.0, t_k * n_features)
    return max(2, math.ceil(k ** (1.0 / depth) - 1e-9))


@dataclass
class VocabTree:
    K: int  # branching factor
    depth: int  # number of levels
    centroids: list[np.ndarray]  # per level (K**(l+1), 128): float32 for inner levels, uint8 for the leaves
    valid: list[np.ndarray]  # per level (K**(l+1),) bool: node exists
    n_train: int  # number of descriptors the tree was built from

    @property
    def n_leaves(self) -> int:
        return int(self.valid[-1].sum())

    def _norms(self, lev: int) -> np.ndarray:
        """Squared norms of the level's centroids (inf for absent nodes), cached."""
        cache = self.__dict__.setdefault("_norm_cache", {})
        if lev not in cache:
            C = self.centroids[lev]
            nn = np.empty(len(C), np.float32)
            step = max(1, _CHUNK_ELEMS // (4 * C.shape[1]))  # in blocks: a float32 copy of every leaf
            for s in range(0, len(C), step):  # centroid was 1.9 GB at 2,000 photos (the first quantize)
                c = C[s : s + step].astype(np.float32)
                nn[s : s + step] = np.einsum("nd,nd->n", c, c)
            nn[~self.valid[lev]] = np.inf
            cache[lev] = nn
        return cache[lev]

    def quantize(self, desc: np.ndarray, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
        """Descend the tree. desc: (N, 128) uint8. Returns (leaf ids (N,) int64, squared distance
        to the leaf centroid (N,) float32)."""
        X = np.asarray(desc, np.float32)
        n, D = X.shape
        node = np.zeros(n, np.int64)
        if n == 0:
            return node, np.zeros(0, np.float32)
        xx = np.einsum("nd,nd->n", X, X)
        best_d = np.zeros(n, np.float32)
        for lev in range(self.depth):
            nn = self._norms(lev)
            if lev == 0:
                d = nn[None, :] - 2.0 * (X @ self.centroids[0].astype(np.float32).T)
                b = np.argmin(d, axis=1)
                node = b.astype(np.int64)
                best_d = d[np.arange(n), b]
                continue
            C3 = self.centroids[lev].reshape(-1, self.K, D)  # children blocks of each parent (leaves uint8)
            N3 = nn.reshape(-1, self.K)
            child = np.empty(n, np.int64)
            order = np.argsort(node, kind="stable")
            sn = node[order]
            cuts = np.flatnonzero(sn[1:] != sn[:-1]) + 1
            starts = np.concatenate([[0], cuts]).tolist()
            ends = np.concatenate([cuts, [n]]).tolist()
            if n >= 3 * len(starts):
                # several points per parent (a batch of photos): one small GEMM per parent; gathering
                # each point's (K, D) children block would copy K*D floats per point
                for s0, s1 in zip(starts, ends, strict=True):
                    par = int(sn[s0])
                    idx = order[s0:s1]
                    d = N3[par][None, :] - 2.0 * (X[idx] @ C3[par].astype(np.float32).T)
                    b = np.argmin(d, axis=1)
                    child[idx] = b
                    best_d[idx] = d[np.arange(len(b)), b]
                node = node * self.K + child
                continue
            for s in range(0, n, chunk):
                pars = node[s : s + chunk]
                Cg = C3[pars]  # (b, K, D)
                if Cg.dtype != np.float32:
                    Cg = Cg.astype(np.float32)
                d = N3[pars] - 2.0 * np.matmul(Cg, X[s : s + chunk, :, None])[:, :, 0]
                b = np.argmin(d, axis=1)
                child[s : s + chunk] = b
                best_d[s : s + chunk] = d[np.arange(len(b)), b]
            node = node * self.K + child
        return node, np.maximum(best_d + xx, 0.0).astype(np.float32)

    def to_bytes(self) -> bytes | bytearray:
        """The tree as an uncompressed .npz (np.load reads it; so does ``from_bytes``, without a
        copy). A tree made by ``build_tree`` was built inside these bytes: they are returned as they
        are (a bytearray: at 2,000 photos the leaf centroids are ~470 MB, and a second copy of them
        was the rebuild's peak); any other tree is copied into a new one."""
        own = self.__dict__.get("_buffer")
        if own is not None:
            return own
        tb = TreeBuffer(self.K, self.depth, self.centroids[0].shape[1], self.n_train,
                        [c.dtype for c in self.centroids])
        for lev in range(self.depth):
            tb.array(f"c{lev}")[...] = self.centroids[lev]
            tb.array(f"v{lev}")[...] = self.valid[lev]
        return tb.finish()

    @classmethod
    def from_bytes(cls, data: bytes | bytearray) -> VocabTree:
        """The tree of ``to_bytes`` (or of any .npz of its arrays). Its arrays are read-only views of
        ``data`` (no copy: at 2,000 photos the leaf centroids are ~470 MB, and a rebuild holds the
        tree and its bytes at once)."""
        with NPY_LOCK:  # headers are parsed here and in lazy npz reads (see sofa_store.npy_lock)
            z: Any = _npz_views(data)
            if z is None:
                z = np.load(io.BytesIO(bytes(data)), allow_pickle=False)
            depth = int(z["depth"])
            return cls(
                K=int(z["K"]),
                depth=depth,
                centroids=[z[f"c{lev}"] for lev in range(depth)],
                valid=[z[f"v{lev}"] for lev in range(depth)],
                n_train=int(z["n_train"]),
            )


class _ViewFile(io.RawIOBase):
    """A read-only file over a buffer without copying it (io.BytesIO copies a bytearray)."""

    def __init__(self, data: bytes | bytearray | memoryview) -> None:
        self._mv = memoryview(data)
        self._pos = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, pos: int, whence: int = 0) -> int:
        base = {0: 0, 1: self._pos, 2: len(self._mv)}[whence]
        self._pos = max(0, base + pos)
        return self._pos

    def read(self, n: int | None = -1) -> bytes:
        end = len(self._mv) if n is None or n < 0 else min(len(self._mv), self._pos + n)
        out = bytes(self._mv[self._pos : end])
        self._pos = max(self._pos, end)
        return out


_ZIP_LOCAL = struct.Struct("<IHHHHHIIIHH")  # local file header (30 bytes), then the name
_ZIP_CENTRAL = struct.Struct("<IHHHHHHIIIHHHHHII")  # central directory header (46 bytes), then the name
_ZIP_END = struct.Struct("<IHHHHIIH")  # end of central directory (22 bytes)
_ZIP_DATE = (1 << 5) | 1  # 1980-01-01: fixed, so the same tree gives the same bytes


class TreeBuffer:
    """The bytes of a tree's .npz (stored, uncompressed), laid out before its arrays are computed:
    ``array(name)`` is a writable view of an entry's data ("K", "depth", "n_train" 0-d int64,
    "c<l>" (K**(l+1), D) centroids of ``dtypes[l]``, "v<l>" (K**(l+1),) bool), so the build
    writes the centroids into the file's bytes directly; ``finish`` writes the headers and CRCs
    and returns the bytes (a bytearray). Entries over 2 GiB are not supported (no ZIP64)."""

    def __init__(self, K: int, depth: int, D: int, n_train: int, dtypes: list[np.dtype]) -> None:
        specs: list[tuple[str, np.dtype, tuple[int, ...]]] = [
            ("K", np.dtype("<i8"), ()), ("depth", np.dtype("<i8"), ()), ("n_train", np.dtype("<i8"), ())]
        for lev in range(depth):
            specs.append((f"c{lev}", np.dtype(dtypes[lev]), (K ** (lev + 1), D)))
            specs.append((f"v{lev}", np.dtype(bool), (K ** (lev + 1),)))
        self._entries: list[tuple[str, int, int, int]] = []  # (name, local header offset, data offset, size)
        self._arrays: dict[str, tuple[np.dtype, tuple[int, ...], int, int]] = {}
        off = 0
        heads: list[tuple[int, bytes]] = []
        for name, dt, shape in specs:
            f = io.BytesIO()
            np.lib.format.write_array_header_1_0(f, {"descr": np.lib.format.dtype_to_descr(dt),
                                                     "fortran_order": False, "shape": shape})
            head = f.getvalue()  # magic, version 1.0 and the header dict, padded to 64 bytes
            fname = (name + ".npy").encode()
            nbytes = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            size = len(head) + nbytes
            if size >= 1 << 31:
                raise ValueError(f"tree entry {name} of {size} bytes: too large for a stored zip entry")
            data_off = off + _ZIP_LOCAL.size + len(fname)
            self._entries.append((name, off, data_off, size))
            self._arrays[name] = (dt, shape, data_off + len(head), nbytes)
            heads.append((data_off, head))
            off = data_off + size
        self._cd_off = off
        cd_size = sum(_ZIP_CENTRAL.size + len(n) + 4 for n, *_ in self._entries)
        self.buffer = bytearray(off + cd_size + _ZIP_END.size)
        for data_off, head in heads:
            self.buffer[data_off : data_off + len(head)] = head
        self.array("K")[...] = K
        self.array("depth")[...] = depth
        self.array("n_train")[...] = n_train

    def array(self, name: str) -> np.ndarray:
        dt, shape, off, nbytes = self._arrays[name]
        return np.frombuffer(self.buffer, dt, nbytes // dt.itemsize, off).reshape(shape)

    def finish(self) -> bytearray:
        buf = self.buffer
        mv = memoryview(buf)
        cd = self._cd_off
        for name, hoff, doff, size in self._entries:
            fname = (name + ".npy").encode()
            crc = zlib.crc32(mv[doff : doff + size])
            buf[hoff : hoff + _ZIP_LOCAL.size] = _ZIP_LOCAL.pack(
                0x04034B50, 20, 0, 0, 0, _ZIP_DATE, crc, size, size, len(fname), 0)
            buf[hoff + _ZIP_LOCAL.size : doff] = fname
            rec = _ZIP_CENTRAL.pack(0x02014B50, 20, 20, 0, 0, 0, _ZIP_DATE, crc, size, size, len(fname), 0, 0, 0, 0,
                                    0, hoff) + fname
            buf[cd : cd + len(rec)] = rec
            cd += len(rec)
        n = len(self._entries)
        buf[cd : cd + _ZIP_END.size] = _ZIP_END.pack(0x06054B50, 0, 0, n, n, cd - self._cd_off, self._cd_off, 0)
        del mv
        return buf


def _npz_views(data: bytes | bytearray) -> dict[str, np.ndarray] | None:
    """The arrays of an uncompressed npz (np.savez) as read-only views of ``data``; None when an
    entry is compressed or not a plain .npy array (then np.load reads it)."""
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(_ViewFile(data)) as zf:
            for info in zf.infolist():
                if info.compress_type != zipfile.ZIP_STORED or not info.filename.endswith(".npy"):
                    return None
                h = info.header_offset
                name_len, extra_len = struct.unpack("<HH", data[h + 26 : h + 30])
                start = h + 30 + name_len + extra_len
                f = io.BytesIO(data[start : start + min(info.file_size, 65_536)])
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    return None
                if fortran or dtype.hasobject:
                    return None
                count = int(np.prod(shape)) if shape else 1
                if f.tell() + count * dtype.itemsize > info.file_size:
                    return None
                a = np.frombuffer(data, dtype, count, start + f.tell()).reshape(shape)
                a.flags.writeable = False  # (views of a bytearray would be writable)
                out[info.filename[:-4]] = a
    except (zipfile.BadZipFile, ValueError, struct.error):
        return None
    return out


def _partial_sqdist(X: np.ndarray, C: np.ndarray, cc: np.ndarray) -> np.ndarray:
    """(N, D), (M, D) float32, cc (M,) = squared norms of C -> (N, M) squared distances minus each
    row's own squared norm (same argmin per row; add it back for the distance). In place on the
    product: one (N, M) array instead of four temporaries."""
    d = X @ C.T
    d *= -2.0
    d += cc[None, :]
    return d


def build_tree(
    desc: np.ndarray,
    t_k: float = 0.9,
    depth: int = 3,
    iters: int = 6,
    train_max: int = 60_000,
    seed: int = 0,
    leaf_iters: int = 3,
    train_per_center: int = 16,
    threads: int = 1,
) -> tuple[VocabTree, np.ndarray, np.ndarray]:
    """Hierarchical k-means of (N, 128) uint8 descriptors.

    Returns (tree, leaf id of every input descriptor (N,) int64, squared distance to its leaf
    centroid (N,) float32). The assignment is the nearest final centroid at every level, i.e.
    what ``tree.quantize`` gives up to float rounding. ``iters`` Lloyd iterations at inner
    levels, ``leaf_iters`` at the last (its groups hold about K points, so a few suffice); the
    root trains on at most ``train_max`` points, deeper nodes on at most ``train_per_center * K``.
    The groups of a level are solved on ``threads`` threads, their random draws made in order
    beforehand: the same tree whatever the thread count.
    """
    X = np.asarray(desc)
    if X.dtype != np.uint8:
        X = X.astype(np.float32)
    n, D = X.shape
    if n < 2:
        raise ValueError(f"need at least 2 descriptors to build a vocabulary, got {n}")
    K = branching(n, t_k, depth)
    rng = np.random.default_rng(seed)
    # the tree is built inside its own bytes (VocabTree.to_bytes): no second copy of its centroids
    tb = TreeBuffer(K, depth, D, n, [np.dtype(np.float32)] * (depth - 1) + [np.dtype(np.uint8)])
    group = np.zeros(n, np.int64)  # node index of each point at the previous level (root = 0)
    n_groups = 1
    centroids: list[np.ndarray] = []
    valid: list[np.ndarray] = []
    dist = np.zeros(n, np.float32)
    for lev in range(depth):
        it = leaf_iters if lev == depth - 1 else iters
        tm = train_max if lev == 0 else min(train_max, train_per_center * K)
        C, V = tb.array(f"c{lev}").reshape(n_groups, K, D), tb.array(f"v{lev}").reshape(n_groups, K)
        child, dist = _kmeans_groups(X, group, n_groups, K, it, tm, rng, C, V, threads=threads)
        centroids.append(C.reshape(n_groups * K, D))
        valid.append(V.reshape(n_groups * K))
        group = group * K + child
        n_groups *= K
        del C, V, child  # (the last level's centroids come rounded to uint8)
    if depth >= 1:
        # leaves are kept as uint8; re-measure distances against the stored (rounded) centroids
        Cl = centroids[-1]
        dist = np.empty(n, np.float32)
        step = max(1, _CHUNK_ELEMS // (16 * D))  # in blocks: a full-size difference array doubled the peak
        for s in range(0, n, step):
            diff = X[s : s + step].astype(np.float32) - Cl[group[s : s + step]].astype(np.float32)
            dist[s : s + step] = np.einsum("nd,nd->n", diff, diff)
    del centroids, valid
    buf = tb.finish()
    tree = VocabTree.from_bytes(buf)
    tree.__dict__["_buffer"] = buf  # to_bytes returns it
    return tree, group, dist.astype(np.float32)


def _kmeans_groups(
    X: np.ndarray,
    group: np.ndarray,
    n_groups: int,
    K: int,
    iters: int,
    train_max: int,
    rng: np.random.Generator,
    C: np.ndarray,
    V: np.ndarray,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """K-means with K centres inside each group of points. X (N, D) uint8 or float32.

    Writes the centroids into C (G, K, D), zeros on entry: float32, or uint8 (the leaves: rounded),
    and the valid flags into V (G, K) bool; returns the child index of every point (N,) and its
    squared distance to it (N,) (to the unrounded centre).
    """
    n, D = X.shape
    as_uint8 = C.dtype == np.uint8
    child = np.zeros(n, np.int64)
    dist = np.zeros(n, np.float32)
    order = np.argsort(group, kind="stable")
    sizes = np.bincount(group, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(sizes)])
    members = [order[starts[g] : starts[g + 1]] for g in range(n_groups)]
    # big groups one by one (dense GEMM), small ones batched by similar size
    big = [g for g in range(n_groups) if sizes[g] > 4 * K]
    small = [g for g in range(n_groups) if 0 < sizes[g] <= 4 * K]
    # the random draws of every group, in the order a single thread makes them (big groups, then
    # the small ones batch by batch), so that the groups may then be solved in any order
    draws = [_draw_one(int(sizes[g]), K, train_max, rng) for g in big]

    def solve_big(k: int) -> None:
        g = big[k]
        idx = members[g]
        # the root's group is every point in order: no copy of X (the biggest array of a build)
        Xg = X if len(idx) == n else X[idx]
        Cg, Vg, lab, dg = _kmeans_one(Xg, K, iters, *draws[k])
        C[g], V[g], child[idx], dist[idx] = (np.rint(Cg) if as_uint8 else Cg), Vg, lab, dg

    ordered_map(solve_big, list(range(len(big))), threads)  # each writes its own group's rows
    batches: list[tuple[list[int], int, np.ndarray, np.ndarray]] = []
    if small:
        small.sort(key=lambda g: (sizes[g], g))
        i = 0
        while i < len(small):
            # batch of groups whose padded size is the size of the last in the batch
            j = i
            budget = max(1, _CHUNK_ELEMS // (K * D))  # padded points per batch
            while j < len(small) and (j - i + 1) * int(sizes[small[j]]) <= budget:
                j += 1
            j = max(j, i + 1)
            batch = small[i:j]
            P = int(sizes[batch[-1]])
            batches.append((batch, P, *_draw_batch(sizes[batch], min(K, P), rng)))
            i = j

    def solve_batch(k: int) -> None:
        batch, P, init, cvalid = batches[k]
        _kmeans_batch(X, [members[g] for g in batch], batch, P, K, iters, init, cvalid, C, V, child, dist)

    ordered_map(solve_batch, list(range(len(batches))), threads)  # disjoint groups and points
    return child, dist


def _draw_one(m: int, K: int, train_max: int, rng: np.random.Generator) -> tuple[np.ndarray | None, np.ndarray]:
    """The random draws of one big group of m points: its training rows (sorted; None: all) and
    its K initial centres among them (sorted)."""
    train = None if m <= train_max else np.sort(rng.choice(m, train_max, replace=False))
    mt = m if train is None else train_max
    return train, np.sort(rng.choice(mt, K, replace=False))


def _draw_batch(sizes: np.ndarray, kk: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The random draws of a batch of small groups (sizes (B,)): initial centre rows (B, kk) int64,
    kk distinct members per group (groups with <= kk points: every member), and their validity."""
    B = len(sizes)
    init = np.zeros((B, kk), np.int64)
    cvalid = np.zeros((B, kk), bool)
    for b, m in enumerate(sizes.tolist()):
        if m <= kk:
            init[b, :m] = np.arange(m)
            cvalid[b, :m] = True
        else:
            init[b] = np.sort(rng.choice(m, kk, replace=False))
            cvalid[b] = True
    return init, cvalid


def _kmeans_one(
    Xg: np.ndarray, K: int, iters: int, train_rows: np.ndarray | None, init_rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """K-means of one big group Xg (m, D) from its draws (_draw_one)."""
    m = len(Xg)
    train = Xg if train_rows is None else Xg[train_rows]
    train = np.asarray(train, np.float32)
    mt = len(train)
    Cg = train[init_rows].copy()
    ones = np.ones(mt, np.float32)
    for _ in range(iters):
        lab = np.argmin(_partial_sqdist(train, Cg, np.einsum("kd,kd->k", Cg, Cg)), axis=1)
        A = sp.csr_matrix((ones, (lab, np.arange(mt))), shape=(K, mt))
        cnt = np.asarray(A.sum(axis=1)).ravel()
        S = A @ train
        nz = cnt > 0
        Cg[nz] = S[nz] / cnt[nz, None]
    # final assignment of every member against the final centres, in blocks of rows small enough
    # that the (rows, D) temporaries stay small too (not only the (rows, K) distances)
    del train, ones
    lab = np.empty(m, np.int64)
    dg = np.empty(m, np.float32)
    step = max(1, _CHUNK_ELEMS // (4 * max(K, Xg.shape[1])))
    cc = np.einsum("kd,kd->k", Cg, Cg)
    for s in range(0, m, step):
        Xs = np.asarray(Xg[s : s + step], np.float32)
        d = _partial_sqdist(Xs, Cg, cc)
        b = np.argmin(d, axis=1)
        lab[s : s + step] = b
        dg[s : s + step] = d[np.arange(len(b)), b] + np.einsum("nd,nd->n", Xs, Xs)
    Vg = np.bincount(lab, minlength=K) > 0
    return Cg, Vg, lab, np.maximum(dg, 0.0)


def _kmeans_batch(
    X: np.ndarray,
    member_lists: list[np.ndarray],
    gids: list[int],
    P: int,
    K: int,
    iters: int,
    init: np.ndarray,
    cvalid: np.ndarray,
    C: np.ndarray,
    V: np.ndarray,
    child: np.ndarray,
    dist: np.ndarray,
) -> None:
    """Padded batched k-means of several small groups (each at most P points).
    X (n, D) uint8 or float32; member_lists[i]: row indices of group gids[i]; writes in place the
    group's centres C (G, K, D) (float32, or uint8: rounded) and valid flags V (G, K) bool, and
    its members' child (n,) int64 and squared distance dist (n,) float32."""
    B = len(gids)
    D = X.shape[1]
    Xp = np.zeros((B, P, D), np.float32)
    mask = np.zeros((B, P), bool)
    sizes = np.array([len(m) for m in member_lists])
    for b, idx in enumerate(member_lists):
        Xp[b, : len(idx)] = X[idx]
        mask[b, : len(idx)] = True
    kk = min(K, P)  # initial centres: ``init`` (B, kk), drawn by _draw_batch
    Cb = np.take_along_axis(Xp, init[:, :, None], axis=1)  # (B, kk, D)
    xx = np.einsum("bpd,bpd->bp", Xp, Xp)
    need_iter = sizes > kk
    for _ in range(iters if need_iter.any() else 0):
        d = _partial_sqdist_batch(Xp, Cb, cvalid)
        lab = np.argmin(d, axis=2)  # (B, P)
        flat = (np.arange(B)[:, None] * kk + lab)[mask]
        cnt = np.bincount(flat, minlength=B * kk).astype(np.float32)
        A = sp.csr_matrix((np.ones(len(flat), np.float32), (flat, np.arange(len(flat)))), shape=(B * kk, len(flat)))
        S = (A @ Xp[mask]).reshape(B, kk, D)
        cnt = cnt.reshape(B, kk)
        upd = (cnt > 0) & need_iter[:, None]
        Cb[upd] = S[upd] / cnt[upd][:, None]
    d = _partial_sqdist_batch(Xp, Cb, cvalid)
    lab = np.argmin(d, axis=2)
    dmin = np.take_along_axis(d, lab[:, :, None], axis=2)[:, :, 0] + xx
    for b, (g, idx) in enumerate(zip(gids, member_lists, strict=True)):
        m = len(idx)
        C[g, :kk] = np.rint(Cb[b]) if C.dtype == np.uint8 else Cb[b]
        used = np.bincount(lab[b, :m], minlength=kk) > 0
        V[g, :kk] = used & cvalid[b]
        child[idx] = lab[b, :m]
        dist[idx] = np.maximum(dmin[b, :m], 0.0)


def _partial_sqdist_batch(Xp: np.ndarray, Cb: np.ndarray, cvalid: np.ndarray) -> np.ndarray:
    """Xp (B, P, D), Cb (B, kk, D) float32, cvalid (B, kk) bool -> (B, P, kk) squared distances
    minus each point's squared norm (as _partial_sqdist), inf for absent centres."""
    cc = np.einsum("bkd,bkd->bk", Cb, Cb)
    cc[~cvalid] = np.inf
    d = np.matmul(Xp, Cb.transpose(0, 2, 1))
    d *= -2.0
    d += cc[:, None, :]
    return d
