"""Who solves which micro point: global point ids, points that share kinematics, and solves
balanced across ranks by their recorded cost.

Micro work need not follow the mesh partition. For one evaluation, every rank contributes a
small table of the points it owns and must have solved (region, global id, recorded cost,
scaled kinematics, curvature estimate); after one ``allgather`` every rank holds the same
table and computes the same plan from it, which therefore depends only on global point ids and
recorded costs, never on the rank count or on timing:

1. **Sharing.** Within a region, points with the same kinematics (bitwise; or, where an error
   budget is given, in one cell of a grid in the scaled kinematics whose side the budget sets,
   ``docs/theory.md`` §11) and the same start state (compared by a 128-bit BLAKE2 digest of the
   state's arrays) form a group; the point of lowest global id is solved, the others take its
   response (exactly when their kinematics are equal, else linearised with its tangent) and
   its trial state.
2. **Assignment** (``balance = "cost"``). Each rank keeps its own solves, in global id order,
   while their cost stays within the mean load; the rest go, most expensive first, to the rank
   with the least load so far (ties: the lower rank). ``"off"``: every solve stays with its
   owner.
3. **Exchange.** Kinematics and start states (the protocol's :class:`ArrayState` arrays) travel
   to the solving rank, the responses and trial states back to the owners of the group's
   points: two rounds of :func:`exchange` (``alltoall`` of the array specs, ``Alltoallv`` of
   the bytes).

The solving rank evaluates its points per region in global id order (one model call per
region and state layout; an empty call where it has none, as before). Results do not depend on
where a point was solved (the models are batch-independent, ``tests/micro/test_rve.py``).

Collective: :class:`WorkPlan` construction and :meth:`WorkPlan.run`.
"""
from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from ..micro.protocol import ArrayState, Kinematics
from .collective import together
from .reuse import KEYS, MAX_MOVE, SIZES, scaled_tangents

log = logging.getLogger(__name__)

__all__ = ["Job", "Result", "WorkPlan", "exchange", "global_point_ids", "assign",
           "concat_states", "put_rows", "state_digests", "local_results", "BALANCE_CHOICES",
           "BALANCE_SLACK"]

BALANCE_CHOICES = ("cost", "off")
#: loads within this fraction of their mean are left as they are (moving points would gain
#: less than the exchange costs)
BALANCE_SLACK = 0.02
#: odd 64-bit multipliers of the kinematics-cell hash
_MIX = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9,
                 0xD6E8FEB86659FD93, 0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53,
                 0x94D049BB133111EB, 0xBF58476D1CE4E5B9, 0x2545F4914F6CDD1D,
                 0x9FB21C651E98DF25, 0xE7037ED1A0B428DB, 0xA0761D6478BD642F], dtype=np.uint64)
#: coordinate quantum of the global point ids, relative to the mesh size: far above the
#: round-off of a Gauss point's coordinates, far below the distance between two of them
ID_QUANTUM = 1e-7


# ---------------------------------------------------------------------- records
@dataclass
class Job:
    """The points of one region that one rank needs solved (rows in the rank's own order).

    Attributes:
        idx: (m,) indices into the region's points.
        F: (m, 2, 2); H: (m, 2, 2, 2) or None.
        state: the start states (m points).
        theta: (m, 12) scaled kinematics (:func:`~.reuse.scaled_kinematics`).
        cost: (m,) recorded cost of each solve.
        kappa: (m, 2) curvature estimates of P and Q (inf: unknown), for inexact sharing.
        weight: (m, 2) the point's [w g, w] (area x gradient bound, area) of the residual
            bound (docs/theory.md §11).
    """

    idx: np.ndarray
    F: np.ndarray
    H: np.ndarray | None
    state: object
    theta: np.ndarray
    cost: np.ndarray
    kappa: np.ndarray
    weight: np.ndarray


@dataclass
class Result:
    """The responses of a :class:`Job`'s rows.

    Attributes:
        fields: name -> (m, size) response fields (flat).
        converged, iterations, residual: (m,) as in the protocol (iterations 0 for rows served
            by another point's solve).
        stable: (m,) bool or None.
        state: the trial states (m points).
        shared: (m,) bool, served by another point's solve.
        theta_src: (m, 12) the scaled kinematics of the solve each row's response comes from.
        error: (m, 2) estimated errors of P and Q of rows linearised from another point's
            solve (0 where exact).
        cost: (m,) 1 + the micro iterations of that solve.
    """

    fields: dict
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    stable: np.ndarray | None
    state: object
    shared: np.ndarray
    theta_src: np.ndarray
    error: np.ndarray
    cost: np.ndarray


# ---------------------------------------------------------------------- helpers
def global_point_ids(comm, X: np.ndarray) -> np.ndarray:
    """Rank-independent global ids (n,) of the owned points with coordinates X (n, 2).

    The ids order all points by (y, x) on a grid of :data:`ID_QUANTUM` times the mesh size.
    Collective (one ``allgather`` of the coordinates).
    """
    parts = comm.allgather(np.ascontiguousarray(X, dtype=float))
    allX = np.concatenate(parts) if parts else np.zeros((0, 2))
    if len(allX) == 0:
        return np.zeros(0, np.int64)
    size = float(np.max(np.ptp(allX, axis=0))) or 1.0
    q = np.round((allX - allX.min(axis=0)) / (ID_QUANTUM * size)).astype(np.int64)
    order = np.lexsort((q[:, 0], q[:, 1]))
    sq = q[order]
    if len(sq) > 1 and np.any(np.all(sq[1:] == sq[:-1], axis=1)):
        raise RuntimeError("global_point_ids: two Gauss points share coordinates")
    gid = np.empty(len(allX), np.int64)
    gid[order] = np.arange(len(allX))
    start = sum(len(p) for p in parts[:comm.rank])
    return gid[start:start + len(X)]


def exchange(comm, outgoing: list) -> list:
    """Send ``outgoing[d]`` (name -> array) to rank d; returns what each rank sent here.

    Collective: one ``alltoall`` of the array specs (names, dtypes, shapes), one ``Alltoallv``
    of the bytes. On one rank the message is returned as is.
    """
    if comm.size == 1:
        return [outgoing[0]]
    specs = [[(k, a.dtype.str, a.shape) for k, a in sorted(msg.items())] for msg in outgoing]
    rspecs = comm.alltoall(specs)
    chunks = [b"".join(np.ascontiguousarray(msg[k]).tobytes() for k, _, _ in sp)
              for msg, sp in zip(outgoing, specs)]
    scounts = np.array([len(c) for c in chunks], dtype=np.int64)
    rcounts = np.array([sum(int(np.dtype(dt).itemsize * np.prod(sh, dtype=np.int64))
                            for _, dt, sh in sp) for sp in rspecs], dtype=np.int64)
    if max(scounts.sum(), rcounts.sum()) >= 2 ** 31:
        raise RuntimeError("workplan.exchange: more than 2 GiB in one exchange")
    sbuf = (np.frombuffer(b"".join(chunks), dtype=np.uint8) if scounts.sum()
            else np.zeros(1, np.uint8))
    rbuf = np.empty(max(int(rcounts.sum()), 1), dtype=np.uint8)
    sdis = np.concatenate([[0], np.cumsum(scounts)[:-1]]).astype(np.int32)
    rdis = np.concatenate([[0], np.cumsum(rcounts)[:-1]]).astype(np.int32)
    comm.Alltoallv([sbuf, (scounts.astype(np.int32), sdis), MPI.BYTE],
                   [rbuf, (rcounts.astype(np.int32), rdis), MPI.BYTE])
    out = []
    for src, sp in enumerate(rspecs):
        off, msg = int(rdis[src]), {}
        for k, dt, sh in sp:
            nb = int(np.dtype(dt).itemsize * np.prod(sh, dtype=np.int64))
            msg[k] = np.frombuffer(rbuf[off:off + nb].tobytes(), dtype=dt).reshape(sh)
            off += nb
        out.append(msg)
    return out


def concat_states(parts: list) -> ArrayState:
    """One ArrayState from several (same array names): :meth:`ArrayState.concatenate`.
    Trailing shapes that differ are padded with zeros to the largest: of one region's states
    only the initial ones are smaller (the network RVE's sensitivities ``Y`` grow from 4 to 12
    columns with the first H drive, and an initial state holds zeros there, unused), so the
    padding changes nothing."""
    return ArrayState.concatenate(parts)


def put_rows(base: ArrayState, idx, part: ArrayState) -> ArrayState:
    """``base`` with the rows ``idx`` taken from ``part`` (:meth:`ArrayState.replaced`,
    trailing shapes padded as in :func:`concat_states`); ``base`` itself when ``idx`` is empty,
    ``part`` itself when ``idx`` is every row in order."""
    idx = np.asarray(idx, dtype=np.int64)
    if len(idx) == 0:
        return base
    if len(idx) == base.n and np.array_equal(idx, np.arange(base.n)):
        return part
    return base.replaced(idx, part)


def _spec(state: ArrayState) -> tuple:
    return tuple((k, a.dtype.str, a.shape[1:]) for k, a in sorted(state.arrays.items()))


def state_digests(state: ArrayState) -> np.ndarray:
    """(n,) 16-byte BLAKE2 digests of each point's state arrays (names, dtypes, shapes and
    bytes), as a (n, 2) uint64 array."""
    out = np.zeros((state.n, 2), np.uint64)
    names = sorted(state.arrays)
    for p in range(state.n):
        h = hashlib.blake2b(digest_size=16)
        for k in names:
            a = np.ascontiguousarray(state.arrays[k][p])
            h.update(f"{k}|{a.dtype.str}|{a.shape}|".encode())
            h.update(a.tobytes())
        out[p] = np.frombuffer(h.digest(), dtype=np.uint64)
    return out


def assign(owner: np.ndarray, cost: np.ndarray, size: int, balance: str) -> np.ndarray:
    """The rank that solves each task (tasks in global id order).

    ``"cost"``: each rank keeps its tasks in order while their summed cost stays within the
    mean load; the rest, most expensive first (then by order), go to the least loaded rank
    (ties: the lower rank). ``"off"``: the owner. Deterministic in (owner, cost).
    """
    owner = np.asarray(owner, dtype=np.int64)
    if balance == "off" or size == 1 or len(owner) == 0:
        return owner.copy()
    cost = np.asarray(cost, dtype=float)
    target = cost.sum() / size
    worker = np.full(len(owner), -1, np.int64)
    load = np.zeros(size)
    for q in range(size):
        mine = np.flatnonzero(owner == q)
        keep = mine[np.cumsum(cost[mine]) <= target * (1 + 1e-12)]
        worker[keep] = q
        load[q] = cost[keep].sum()
    pool = np.flatnonzero(worker < 0)
    pool = pool[np.lexsort((pool, -cost[pool]))]
    for t in pool:
        d = int(np.argmin(load))
        worker[t] = d
        load[d] += cost[t]
    return worker


def local_results(jobs: list, call) -> list:
    """Every job solved on its own rank, one model call per region (:class:`Result` per
    region; nothing shared). Local."""
    out = []
    for k, job in enumerate(jobs):
        resp = call(k, Kinematics(job.F, job.H), job.state)
        m = len(job.idx)
        its = np.asarray(resp.iterations)
        out.append(Result(_flat_fields(resp, m), np.asarray(resp.converged, bool), its,
                          np.asarray(resp.residual),
                          None if resp.stable is None else np.asarray(resp.stable, bool),
                          resp.state, np.zeros(m, bool), job.theta, np.zeros((m, 2)),
                          1.0 + its.astype(float)))
    return out


def _flat_fields(resp, n: int) -> dict:
    out = {}
    for k in KEYS:
        v = getattr(resp, k)
        if v is not None:
            out[k] = np.reshape(np.asarray(v, dtype=float), (n, SIZES[k]))
    return out


# ---------------------------------------------------------------------- the plan
class WorkPlan:
    """Global point ids of the regions' points, and :meth:`run` (share, balance, exchange).

    Args:
        comm: the mesh communicator.
        X: (n_own, 2) coordinates of the owned Gauss points.
        regions: the coupler's regions (``points`` index X).
        share: form groups of points that share kinematics.
        balance: ``"cost"`` or ``"off"``.
        ell: the macro length ℓ of the scaled kinematics (:func:`~.reuse.scaled_kinematics`).

    Collective: construction (ids) and :meth:`run`.
    """

    def __init__(self, comm, X, regions, *, share: bool, balance: str, ell: float = 1.0):
        if balance not in BALANCE_CHOICES:
            raise ValueError(f"balance: expected one of {list(BALANCE_CHOICES)}, got {balance!r}")
        self.comm, self.share, self.balance = comm, bool(share), balance
        self.ell = float(ell)
        gid = global_point_ids(comm, X)
        self.gids = [gid[np.asarray(r.points, dtype=np.int64)] for r in regions]
        self.last = {"moved": 0, "moved_here": 0, "groups": 0, "loads": [0.0] * comm.size}

    # ------------------------------------------------------------------ planning
    def _radii(self, jobs: list, c_max: float, tangent: bool) -> list:
        """Per region the θ distance r the budget allows for its heaviest point with its
        smallest curvature (docs/theory.md §11; 0: exact sharing only): the grid of
        :meth:`_cell_keys` has cells of diagonal r. Collective (one small allreduce) when
        inexact."""
        nreg = len(jobs)
        if not (self.share and c_max > 0 and tangent):
            return [0.0] * nreg
        loc = np.full((nreg, 4), [-np.inf, -np.inf, np.inf, np.inf])
        for k, job in enumerate(jobs):
            if len(job.idx):
                fin = np.isfinite(job.kappa).all(axis=1)
                loc[k, :2] = job.weight.max(axis=0)
                if np.any(fin):
                    loc[k, 2:] = job.kappa[fin].min(axis=0)
        if self.comm.size > 1:
            hi, lo = np.empty((nreg, 2)), np.empty((nreg, 2))
            self.comm.Allreduce(np.ascontiguousarray(loc[:, :2]), hi, op=MPI.MAX)
            self.comm.Allreduce(np.ascontiguousarray(loc[:, 2:]), lo, op=MPI.MIN)
            loc = np.hstack([hi, lo])
        out = []
        for wg, w, kp, kq in loc:
            if not (np.isfinite(kp) and np.isfinite(kq)):
                out.append(0.0)
                continue
            den = wg * kp + w * kq
            out.append(MAX_MOVE if den <= 0 else min(MAX_MOVE, float(np.sqrt(2 * c_max / den))))
        return out

    @staticmethod
    def _cell_keys(theta: np.ndarray, radius: float) -> tuple:
        """(cells, keys): the grid cell of each row (θ itself for exact sharing) and a 64-bit
        hash of it (equal cells have equal keys; a collision only adds a candidate that the
        exact comparison of cells then rejects)."""
        cells = theta if radius == 0.0 else np.floor(theta / (radius / np.sqrt(12.0)))
        v = np.ascontiguousarray(cells, dtype=float).view(np.uint64)
        with np.errstate(over="ignore"):
            h = (v * _MIX[: v.shape[1]]).sum(axis=1, dtype=np.uint64)
            h ^= h >> np.uint64(29)
        return cells, h

    def _groups(self, tab: dict, c_max: float, tangent: bool, key=None) -> np.ndarray:
        """rep[i]: the task (index into the gid-sorted table) whose solve task i takes.

        Tasks of a region with equal ``key`` (default: the kinematics cell hash,
        :meth:`_cell_keys`: bitwise equal θ for exact sharing; within a budget, one cell of a
        grid of side ``r / √12`` in θ, so that any two of them are within r, :meth:`_radii`)
        form a candidate group led by its task of lowest global id; a member whose cell
        differs from the leader's (a hash collision) or that fails its own bound against the
        leader's curvature stays alone. O(T log T).
        """
        T = len(tab["gid"])
        rep = np.arange(T)
        if not self.share or T < 2:
            return rep
        key = tab["key"] if key is None else key
        inexact = c_max > 0 and tangent
        for k in np.unique(tab["region"]):
            rows = np.flatnonzero(tab["region"] == k)        # in gid order
            if len(rows) < 2:
                continue
            kr = key[rows]
            if kr.ndim > 1:
                kr = np.ascontiguousarray(kr).view(np.dtype((np.void, kr.dtype.itemsize
                                                             * kr.shape[1]))).reshape(-1)
            _, first, inv = np.unique(kr, return_index=True, return_inverse=True)
            lead = first[inv.reshape(-1)]                    # first occurrence: lowest gid
            cand = np.flatnonzero(lead != np.arange(len(rows)))
            if len(cand) == 0:
                continue
            th, cells = tab["theta"][rows], tab["cell"][rows]
            kap, wt = tab["kappa"][rows], tab["weight"][rows]
            a = lead[cand]
            same_cell = np.all(cells[cand] == cells[a], axis=1)
            d = th[cand] - th[a]
            d2 = np.einsum("pk,pk->p", d, d)
            with np.errstate(invalid="ignore"):
                c = 0.5 * d2 * (wt[cand, 0] * kap[a, 0] + wt[cand, 1] * kap[a, 1])
                near = inexact & np.isfinite(kap[a]).all(axis=1) & (c <= c_max) & \
                    (np.sqrt(d2) <= MAX_MOVE)
            ok = same_cell & ((d2 == 0) | near)
            rep[rows[cand[ok]]] = rows[a[ok]]
        return rep

    def run(self, jobs: list, call, want, c_max: float, local_digests) -> list:
        """Solve the jobs' points (one :class:`Job` per region) and return one
        :class:`Result` per region. Collective.

        A first, small round (the hashed kinematics cells and each rank's summed cost) decides
        whether anything can be shared or moved; if not (no two points of a region in one cell,
        the ranks' loads within :data:`BALANCE_SLACK` of their mean or ``balance = "off"``),
        every rank solves its own points at once.

        Args:
            jobs: this rank's jobs, in region order.
            call: ``call(k, kin, state) -> MicroResponse`` evaluates region k's model (the
                coupler times and counts it).
            want: what the evaluation asks for (inexact sharing needs tangents).
            c_max: the largest contribution to the residual bound one point may add
                (docs/theory.md §11); 0: only exact sharing.
            local_digests: ``local_digests(k, rows) -> (len(rows), 2) uint64`` digests of the
                start states of rows of job k (asked only for points in candidate groups).
        """
        comm, size, me = self.comm, self.comm.size, self.comm.rank
        radii = self._radii(jobs, c_max, want.tangent)
        cells, keys = [], []
        for k, job in enumerate(jobs):
            c, h = self._cell_keys(job.theta, radii[k])
            cells.append(c)
            keys.append(h)
        load = sum(float(np.sum(job.cost)) for job in jobs)
        pre = (load, [h for h in keys]) if self.share else (load, None)
        got = comm.allgather(pre) if size > 1 else [pre]
        loads = np.array([g[0] for g in got])
        dup = False
        if self.share:
            for k in range(len(jobs)):
                allk = np.concatenate([g[1][k] for g in got])
                if len(allk) > 1 and len(np.unique(allk)) < len(allk):
                    dup = True
                    break
        uneven = (self.balance == "cost" and size > 1 and loads.sum() > 0
                  and loads.max() > (1 + BALANCE_SLACK) * loads.mean())
        if not dup and not uneven:
            self.last = {"moved": 0, "moved_here": 0, "groups": 0, "loads": loads.tolist()}
            with together(comm, "micro model evaluation"):
                return local_results(jobs, call)
        mine = {"gid": [], "region": [], "row": [], "cost": [], "theta": [], "kappa": [],
                "weight": [], "key": [], "cell": []}
        for k, job in enumerate(jobs):
            m = len(job.idx)
            mine["gid"].append(self.gids[k][job.idx])
            mine["region"].append(np.full(m, k, np.int64))
            mine["row"].append(np.arange(m, dtype=np.int64))
            mine["cost"].append(np.asarray(job.cost, dtype=float))
            mine["theta"].append(job.theta)
            mine["kappa"].append(job.kappa)
            mine["weight"].append(job.weight)
            mine["key"].append(keys[k])
            mine["cell"].append(cells[k])
        mine = {k: np.concatenate(v) if v else np.zeros(0) for k, v in mine.items()}
        parts = comm.allgather(mine) if size > 1 else [mine]
        tab = {k: np.concatenate([p[k] for p in parts]) for k in mine}
        tab["owner"] = np.concatenate([np.full(len(p["gid"]), q, np.int64)
                                       for q, p in enumerate(parts)])
        order = np.argsort(tab["gid"], kind="stable")
        tab = {k: v[order] for k, v in tab.items()}
        T = len(tab["gid"])
        rep = self._groups(tab, c_max, want.tangent)
        # the start states of grouped points must be equal: compare digests, and group the
        # candidates again by (kinematics cell, start state)
        grouped = np.flatnonzero(rep != np.arange(T))
        if len(grouped):
            cand = np.unique(np.concatenate([grouped, rep[grouped]]))
            ask = cand[tab["owner"][cand] == me]
            dig = np.zeros((len(ask), 2), np.uint64)
            for k in np.unique(tab["region"][ask]) if len(ask) else []:
                sel = tab["region"][ask] == k
                dig[sel] = local_digests(int(k), tab["row"][ask[sel]])
            got = comm.allgather((ask, dig)) if size > 1 else [(ask, dig)]
            key = np.zeros((T, 3), np.uint64)
            key[:, 0] = tab["key"]
            key[:, 1] = np.arange(T, dtype=np.uint64)      # not a candidate: alone
            for a, d in got:
                key[a, 1:] = d
            rep = self._groups(tab, c_max, want.tangent, key=key)
        reps = np.flatnonzero(rep == np.arange(T))
        worker = np.full(T, -1, np.int64)
        worker[reps] = assign(tab["owner"][reps], tab["cost"][reps], size, self.balance)
        load = np.zeros(size)
        np.add.at(load, worker[reps], tab["cost"][reps])
        off = worker[reps] != tab["owner"][reps]
        self.last = {"moved": int(np.count_nonzero(off)),
                     "moved_here": int(np.count_nonzero(off & (tab["owner"][reps] == me))),
                     "groups": int(T - len(reps)), "loads": load.tolist()}

        # ---- round 1: kinematics and start states to the solving ranks
        send = [dict() for _ in range(size)]
        go = reps[(tab["owner"][reps] == me) & (worker[reps] != me)]
        for d in np.unique(worker[go]) if len(go) else []:
            sel = go[worker[go] == d]
            for k in np.unique(tab["region"][sel]):
                s = sel[tab["region"][sel] == k]
                rows = tab["row"][s]
                job = jobs[int(k)]
                msg = send[int(d)]
                msg[f"{k}.gid"] = tab["gid"][s]
                msg[f"{k}.F"] = job.F[rows]
                if job.H is not None:
                    msg[f"{k}.H"] = job.H[rows]
                for name, a in job.state.take(rows).arrays.items():
                    msg[f"{k}.s.{name}"] = a
        recv = exchange(comm, send)

        # ---- solve what this rank was given, per region, in global id order
        solved = {}          # region -> list of parts (arrays keyed like a message)
        with together(comm, "micro model evaluation"):
            for k, job in enumerate(jobs):
                batches = {}     # spec -> list of (gid, F, H, state)
                here = reps[(worker[reps] == me) & (tab["region"][reps] == k)
                            & (tab["owner"][reps] == me)]
                if len(here):
                    rows = tab["row"][here]
                    st = job.state.take(rows)
                    batches.setdefault(_spec(st), []).append(
                        (tab["gid"][here], job.F[rows], None if job.H is None else job.H[rows], st))
                for src, msg in enumerate(recv):
                    if src == me or f"{k}.gid" not in msg:
                        continue
                    g = msg[f"{k}.gid"]
                    pre = f"{k}.s."
                    st = ArrayState(len(g), {key[len(pre):]: a for key, a in msg.items()
                                             if key.startswith(pre)})
                    batches.setdefault(_spec(st), []).append((g, msg[f"{k}.F"], msg.get(f"{k}.H"),
                                                              st))
                if not batches:      # one (empty) call per region and evaluation, as before
                    e = np.zeros(0, np.int64)
                    batches[_spec(job.state)] = [(e, job.F[:0],
                                                  None if job.H is None else job.H[:0],
                                                  job.state.take(e))]
                outs = []
                for spec in sorted(batches, key=str):
                    b = batches[spec]
                    g = np.concatenate([x[0] for x in b])
                    o = np.argsort(g, kind="stable")
                    F = np.concatenate([x[1] for x in b])[o]
                    H = None if b[0][2] is None else np.concatenate([x[2] for x in b])[o]
                    st = concat_states([x[3] for x in b])
                    st = st.take(o) if len(o) else st
                    resp = call(k, Kinematics(F, H), st)
                    n = len(g)
                    part = {"gid": g[o], "converged": np.asarray(resp.converged, bool),
                            "iterations": np.asarray(resp.iterations, np.int64),
                            "residual": np.asarray(resp.residual, float),
                            "stable": (np.full(n, -1, np.int8) if resp.stable is None
                                       else np.asarray(resp.stable, bool).astype(np.int8))}
                    for name, v in _flat_fields(resp, n).items():
                        part[f"f.{name}"] = v
                    part["state"] = resp.state
                    outs.append(part)
                solved[k] = outs

        # ---- round 2: responses to the owners of each group's points
        dest = np.zeros((T, size), bool)           # [solve task, rank]: rank needs it
        here = worker[rep] == me
        dest[rep[here], tab["owner"][here]] = True
        back = [dict() for _ in range(size)]
        local = {}                                 # region -> list of parts for this rank
        for k, outs in solved.items():
            for j, part in enumerate(outs):
                if len(part["gid"]) == 0:
                    continue
                # task index of each solved gid
                tpos = np.searchsorted(tab["gid"], part["gid"])
                for d in range(size):
                    sel = dest[tpos, d]
                    if not np.any(sel):
                        continue
                    sub = {key: v[sel] for key, v in part.items() if key != "state"}
                    sub["state"] = part["state"].take(np.flatnonzero(sel))
                    if d == me:
                        local.setdefault(k, []).append(sub)
                        continue
                    for key, v in sub.items():
                        if key == "state":
                            for name, a in v.arrays.items():
                                back[d][f"{k}.{j}.s.{name}"] = a
                        else:
                            back[d][f"{k}.{j}.{key}"] = v
        got = exchange(comm, back)
        for src, msg in enumerate(got):
            if src == me:
                continue
            heads = sorted({tuple(key.split(".")[:2]) for key in msg})
            for ks, js in heads:
                pre = f"{ks}.{js}."
                sub = {key[len(pre):]: v for key, v in msg.items() if key.startswith(pre)}
                st = ArrayState(len(sub["gid"]), {key[2:]: v for key, v in sub.items()
                                                  if key.startswith("s.")})
                sub = {key: v for key, v in sub.items() if not key.startswith("s.")}
                sub["state"] = st
                local.setdefault(int(ks), []).append(sub)

        # ---- every job row takes its group's response
        results = []
        for k, job in enumerate(jobs):
            results.append(self._result(k, job, local.get(k, []), tab, rep, want))
        return results

    def _result(self, k, job, parts, tab, rep, want) -> Result:
        m = len(job.idx)
        gids = self.gids[k][job.idx]
        if m == 0:
            z = np.zeros(0)
            return Result({}, np.zeros(0, bool), np.zeros(0, np.int64), z, None,
                          job.state.take(np.zeros(0, np.int64)), np.zeros(0, bool),
                          np.zeros((0, 12)), np.zeros((0, 2)), z)
        gid_all = np.concatenate([p["gid"] for p in parts])
        o = np.argsort(gid_all)
        gid_all = gid_all[o]
        cat = {key: np.concatenate([p[key] for p in parts])[o] for key in parts[0]
               if key != "state"}
        st_all = concat_states([p["state"] for p in parts]).take(o)
        tpos = np.searchsorted(tab["gid"], gids)       # task of each row
        rtask = rep[tpos]                              # task of the solve each row takes
        src = np.searchsorted(gid_all, tab["gid"][rtask])
        if not np.array_equal(gid_all[src], tab["gid"][rtask]):
            raise RuntimeError("WorkPlan: a response did not come back")
        shared = rtask != tpos
        fields = {key[2:]: v[src] for key, v in cat.items() if key.startswith("f.")}
        theta_src = tab["theta"][rtask]
        error = np.zeros((m, 2))
        d = job.theta - theta_src
        inexact = shared & np.any(d != 0, axis=1)
        if np.any(inexact) and "dPdF" in fields:
            i = np.flatnonzero(inexact)
            AP, AQ = scaled_tangents({n: v[i] for n, v in fields.items()}, len(i), self.ell,
                               "Q" in fields)
            fields["P"] = fields["P"].copy()
            fields["P"][i] += np.einsum("pij,pj->pi", AP, d[i])
            if AQ is not None:
                fields["Q"] = fields["Q"].copy()
                fields["Q"][i] += np.einsum("pij,pj->pi", AQ, d[i])
            d2 = np.einsum("pk,pk->p", d[i], d[i])
            error[i] = 0.5 * d2[:, None] * tab["kappa"][rtask[i]]
        stable = cat["stable"][src]
        stable = None if np.all(stable < 0) else stable != 0
        iters = np.where(shared, 0, cat["iterations"][src])
        return Result(fields, cat["converged"][src], iters, cat["residual"][src], stable,
                      st_all.take(src), shared, theta_src, error,
                      1.0 + cat["iterations"][src])
