"""The mechanism: bodies and joints compiled into index arrays, its loops and degrees of
freedom; loop closure (:class:`~.closure.LoopClosure`) and inverse dynamics
(:class:`~.forces.LinkageForces`) are its bases."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...._typing import Array
from ....errors import ModelError, shown
from ....units import G
from .closure import (
    STRUCTURES,
    LoopClosure,
)
from .forces import LinkageForces, load_function
from .parts import (
    GROUND,
    Body,
    BodyTorque,
    DOFError,
    PointForce,
    Prismatic,
    Revolute,
    Spring,
    as_point,
)


def _nonneg(what: str, v) -> None:
    if not (np.isfinite(np.real(v)) and np.real(v) >= 0):
        raise ModelError(f"{what} must be a finite number >= 0, got {shown(v)}")


class Mechanism(LoopClosure, LinkageForces):
    """A planar closed-loop mechanism driven by a crank, described by data.

    Parameters
    ----------
    bodies : sequence of Body
        The moving bodies.
    joints : sequence of Revolute or Prismatic
        Joints; ``"ground"`` names the frame.
    crank : str
        The driven body; it must have a revolute joint to the ground.
    slide : (str, (float, float) or str)
        The output: a body and a drawn point of it (or the name of one of its
        ``points``) whose height is the slide position (``s`` from TDC positive down).
    psi_ref : float
        Crank angle of the drawing, from the upward vertical [rad].
    loads : sequence of PointForce, BodyTorque or Spring
        Applied loads other than gravity and the process.
    process : callable or object with ``.force(h)``, optional
        Process force on the slide [N] (``+y``, resisting the down-stroke), a function
        of the height above BDC ``h`` [m], acting while the slide moves down. It must
        accept complex ``h`` for :func:`sensitivities`.
    gravity : float
        Gravitational acceleration [m/s^2], acting along ``-y``.
    name : str
        A label.
    warm : Mechanism, optional
        A solved mechanism of the same structure and a similar design (an optimiser's
        previous iterate): its solution seeds this one's (one batched Newton instead of
        the continuation; the continuation is the fallback).

    Raises
    ------
    ModelError
        Unknown or duplicate names, bad values.
    DOFError
        The Gruebler count is not 1 (redundant or missing constraints); the count
        found is in the message and in ``.count``.
    """

    def __init__(
        self,
        bodies: Sequence[Body],
        joints: Sequence[Revolute | Prismatic],
        crank: str,
        slide: tuple,
        psi_ref: float = 0.0,
        loads: Sequence = (),
        process=None,
        gravity: float = G,
        name: str = "linkage",
        warm: Mechanism | None = None,
    ):
        self.name = name
        self.bodies = tuple(bodies)
        self.joints = tuple(joints)
        self.loads = tuple(loads)
        self.gravity = gravity
        self.psi_ref = psi_ref
        self._process = load_function(process)
        names = [b.name for b in self.bodies]
        if GROUND in names:
            raise ModelError(f"{GROUND!r} is the frame; do not list it among the bodies")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ModelError(f"duplicate body names: {dup}")
        self._names = [GROUND] + names
        self._index = {n: i for i, n in enumerate(self._names)}
        for b in self.bodies:
            _nonneg(f"mass of body {b.name!r} [kg]", b.mass)
            _nonneg(f"inertia of body {b.name!r} [kg m^2]", b.inertia)
        jn = []
        for k, j in enumerate(self.joints):
            if not isinstance(j, Revolute | Prismatic):
                raise ModelError(f"joint {k} must be a Revolute or a Prismatic, got {j!r}")
            for side in (j.a, j.b):
                if side not in self._index:
                    raise ModelError(
                        f"joint {k} ({j!r}) names the unknown body {side!r}; bodies: {self._names}"
                    )
            if j.a == j.b:
                raise ModelError(f"joint {k} joins body {j.a!r} to itself")
            _nonneg(f"friction coefficient of joint {k}", j.mu)
            if isinstance(j, Revolute):
                _nonneg(f"pin radius of joint {k} [m]", j.radius)
            jn.append(j.name or f"{'R' if isinstance(j, Revolute) else 'P'}{k}:{j.a}-{j.b}")
        if len(set(jn)) != len(jn):
            raise ModelError(f"duplicate joint names: {jn}")
        self.joint_names = tuple(jn)
        self.rev = [j for j in self.joints if isinstance(j, Revolute)]
        self.pri = [j for j in self.joints if isinstance(j, Prismatic)]
        pairs = list(zip(jn, self.joints, strict=True))
        self.rev_names = [n for n, j in pairs if isinstance(j, Revolute)]
        self.pri_names = [n for n, j in pairs if isinstance(j, Prismatic)]

        nb = len(self.bodies)
        count = 3 * nb - 2 * len(self.joints)
        if count != 1:
            kind = "a constraint is missing" if count > 1 else "a constraint is redundant"
            raise DOFError(
                f"mechanism {name!r}: Gruebler count 3 x {nb} bodies - 2 x {len(self.joints)} "
                f"joints = {count} degrees of freedom; a crank drive needs exactly 1 "
                f"({kind}: {abs(count - 1)} too {'few' if count > 1 else 'many'} joint equations)",
                count,
            )
        if crank not in self._index or crank == GROUND:
            raise ModelError(f"crank {crank!r} is not a moving body; bodies: {names}")
        if not any({j.a, j.b} == {GROUND, crank} for j in self.rev):
            raise ModelError(f"crank {crank!r} needs a revolute joint to {GROUND!r}")
        self.crank = crank
        if slide[0] not in self._index or slide[0] == GROUND:
            raise ModelError(f"slide body {slide[0]!r} is not a moving body; bodies: {names}")
        at = slide[1]
        if isinstance(at, str):
            pts = self.bodies[self._index[slide[0]] - 1].points
            if at not in pts:
                raise ModelError(f"body {slide[0]!r} has no point {at!r}; points: {sorted(pts)}")
            at = pts[at]
        self.slide = (slide[0], as_point(at))
        for ld in self.loads:
            if not isinstance(ld, PointForce | BodyTorque | Spring):
                raise ModelError(f"a load must be a PointForce, BodyTorque or Spring, got {ld!r}")
            for bn in [getattr(ld, "body", None), getattr(ld, "a", None), getattr(ld, "b", None)]:
                if bn is not None and bn not in self._index:
                    raise ModelError(f"load {ld!r} names the unknown body {bn!r}")
            if isinstance(ld, Spring) and not (
                np.real(ld.stiffness) > 0 and np.real(ld.free_length) >= 0
            ):
                raise ModelError(f"spring {ld!r}: stiffness must be > 0 N/m and free length >= 0 m")
        if not np.isfinite(np.real(psi_ref)):
            raise ModelError(f"psi_ref must be a finite crank angle [rad], got {shown(psi_ref)}")
        self._compile()
        self._nodes = None
        self._dead = None
        self._dead_seeded: tuple | None = None  # (seed, its dead centres on this design)
        self._warm = warm
        self._cache: dict = {}
        self._warm_dead = None
        if warm is not None and warm._dead is not None:
            self._warm_dead = (warm._dead.psi_tdc, warm._dead.psi_bdc)

    # ----- compilation --------------------------------------------------------------
    def _body_index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise ModelError(f"unknown body {name!r}; bodies: {self._names}") from None

    def _compile(self) -> None:
        nb = len(self.bodies)
        pts: list[list] = [[] for _ in range(nb + 1)]
        for j in self.joints:
            p = as_point(j.at)
            pts[self._index[j.a]].append(p)
            pts[self._index[j.b]].append(p)
        allp = [p for ps in pts for p in ps]
        origin = [np.zeros(2)]
        for i, b in enumerate(self.bodies, start=1):
            if b.com is not None:
                origin.append(np.asarray(as_point(b.com)))
            elif pts[i]:
                origin.append(np.mean(np.asarray(pts[i]), axis=0))
            else:
                raise ModelError(f"body {b.name!r} has no joint")
        self._origin = np.stack(origin)  # (nb+1, 2)
        dt = self._origin.dtype
        arr = np.asarray(allp)
        ext = np.real(arr.max(axis=0) - arr.min(axis=0)) if arr.size else np.ones(2)
        self.length_scale = float(max(np.max(ext), 1e-3))

        n = 3 * nb
        self.n = n
        ncol = n + 1  # last column collects the ground's (discarded)

        def col(b, k):
            return 3 * (b - 1) + k if b > 0 else n

        nr, npr = len(self.rev), len(self.pri)
        self._nr, self._np = nr, npr
        ra = np.array([self._index[j.a] for j in self.rev], dtype=int)
        rb = np.array([self._index[j.b] for j in self.rev], dtype=int)
        pa = np.array([self._index[j.a] for j in self.pri], dtype=int)
        pb = np.array([self._index[j.b] for j in self.pri], dtype=int)
        rat = np.array([as_point(j.at) for j in self.rev]).reshape(nr, 2)
        pat = np.array([as_point(j.at) for j in self.pri]).reshape(npr, 2)
        self._ra, self._rb, self._pa, self._pb = ra, rb, pa, pb
        self._ra_loc = rat - self._origin[ra]
        self._rb_loc = rat - self._origin[rb]
        self._pa_loc = pat - self._origin[pa]
        self._pb_loc = pat - self._origin[pb]
        ax = np.array([as_point(j.axis) for j in self.pri]).reshape(npr, 2)
        axn = np.sqrt(ax[:, 0] * ax[:, 0] + ax[:, 1] * ax[:, 1]) if npr else np.zeros(0)
        if npr and np.any(np.real(axn) <= 0):
            raise ModelError("a prismatic joint has a zero axis")
        self._u0 = ax / axn[:, None] if npr else ax
        # guide normal: the axis turned clockwise by 90 deg (u = (0, 1) gives n = (1, 0))
        self._n0 = np.stack([self._u0[:, 1], -self._u0[:, 0]], axis=1) if npr else ax
        self._ic = self._index[self.crank]
        self.m = 2 * nr + 2 * npr + 1
        # one gather for every rotated local vector: ra, rb, pa, pb, guide normals
        self._gidx = np.concatenate([ra, rb, pa, pb, pa]).astype(int)
        self._gloc = np.concatenate(
            [self._ra_loc, self._rb_loc, self._pa_loc, self._pb_loc, self._n0]
        ).reshape(-1, 2)
        cuts = np.cumsum([0, nr, nr, npr, npr, npr])
        self._gsl = {
            k: slice(int(cuts[i]), int(cuts[i + 1]))
            for i, k in enumerate(["ra", "rb", "pa", "pb", "n"])
        }

        # constant entries and the positions of the variable ones
        J0 = np.zeros((self.m, ncol))
        for k in range(nr):
            a, b = ra[k], rb[k]
            J0[2 * k, col(a, 0)] = 1
            J0[2 * k + 1, col(a, 1)] = 1
            J0[2 * k, col(b, 0)] = -1
            J0[2 * k + 1, col(b, 1)] = -1
        for k in range(npr):
            r2 = 2 * nr + 2 * k + 1
            J0[r2, col(pb[k], 2)] = 1
            J0[r2, col(pa[k], 2)] = -1
        J0[self.m - 1, col(self._ic, 2)] = 1
        J0[:, n] = 0.0
        self._J0 = J0
        rows, cols = [], []
        rr = 2 * np.arange(nr)
        # revolute: d/dphi_a = (-ry_a, rx_a), d/dphi_b = (ry_b, -rx_b)
        rows += [rr, rr + 1, rr, rr + 1]
        cols += [
            [col(a, 2) for a in ra],
            [col(a, 2) for a in ra],
            [col(b, 2) for b in rb],
            [col(b, 2) for b in rb],
        ]
        pr = 2 * nr + 2 * np.arange(npr)
        rows += [pr] * 6
        cols += [
            [col(b, 0) for b in pb],
            [col(b, 1) for b in pb],
            [col(b, 2) for b in pb],
            [col(a, 0) for a in pa],
            [col(a, 1) for a in pa],
            [col(a, 2) for a in pa],
        ]
        self._jrows = np.concatenate([np.asarray(r, dtype=int) for r in rows])
        self._jcols = np.concatenate([np.asarray(c, dtype=int) for c in cols])

        # mass matrix (frame origins are the centres of mass of bodies with a com)
        mass = np.zeros(
            (nb + 1, 3),
            dtype=np.result_type(
                dt, *[b.mass for b in self.bodies], *[b.inertia for b in self.bodies]
            ),
        )
        for i, b in enumerate(self.bodies, start=1):
            mass[i] = (b.mass, b.mass, b.inertia)  # about the frame origin = the com
        self._mass = mass  # (nb+1, 3)
        self._mdiag = mass[1:].reshape(-1)
        # one-hot maps for scattering per-joint quantities to the bodies
        self._Ra = np.eye(nb + 1)[ra] if nr else np.zeros((0, nb + 1))
        self._Rb = np.eye(nb + 1)[rb] if nr else np.zeros((0, nb + 1))
        self._Pa = np.eye(nb + 1)[pa] if npr else np.zeros((0, nb + 1))
        self._Pb = np.eye(nb + 1)[pb] if npr else np.zeros((0, nb + 1))
        self._mu_r = np.array([j.mu * j.radius for j in self.rev])
        self._mu_p = np.array([j.mu for j in self.pri])
        self._friction = bool(np.any(np.real(self._mu_r) != 0) or np.any(np.real(self._mu_p) != 0))
        self._loops = self._find_loops()
        # elimination of the translations (see ReducedSolver)
        rr = np.arange(2 * nr)
        rp = 2 * nr + 2 * np.arange(npr)
        rc = np.concatenate([2 * nr + 2 * np.arange(npr) + 1, [self.m - 1]]).astype(int)
        T = np.array([3 * i + k for i in range(nb) for k in (0, 1)], dtype=int)
        P = np.array([3 * i + 2 for i in range(nb)], dtype=int)
        # the elimination depends on the joint structure only: computed once per structure
        key = (nb, self._ic, tuple(ra), tuple(rb), tuple(pa), tuple(pb))
        if key not in STRUCTURES:
            At = J0[rr][:, T]
            red = None
            U, S, _ = np.linalg.svd(At) if At.size else (None, np.zeros(0), None)
            if At.size and np.sum(S > 1e-10 * S[0]) == 2 * nb:
                red = (rr, rp, rc, T, P, np.linalg.pinv(At), U[:, 2 * nb :].T)
            STRUCTURES[key] = red
        self._red = STRUCTURES[key]
        self._kernel_args: dict = {}

    def _karg(self, dt) -> tuple | None:
        """This mechanism as the compiled kernels (:mod:`.compiled`) take
        it, for numbers of type ``dt``; None without the elimination of the translations
        (then the numpy path of :class:`ReducedSolver` solves)."""
        if self._red is None:
            return None
        dt = np.dtype(dt)
        a = self._kernel_args.get(dt.char)
        if a is None:
            rr, rp, rc, T, P, Ap, Nl = self._red

            def i(v):
                return np.ascontiguousarray(v, dtype=np.int64)

            a = (
                dt.type(self.psi_ref),
                i(self._gidx),
                np.ascontiguousarray(self._gloc, dtype=dt),
                *(i(v) for v in (self._ra, self._rb, self._pa, self._pb)),
                int(self._ic),
                int(self._nr),
                int(self._np),
                *(i(v) for v in (rr, rp, rc, T, P)),
                np.ascontiguousarray(Ap, dtype=float),
                np.ascontiguousarray(Nl, dtype=float),
            )
            self._kernel_args[dt.char] = a
        return a

    def _find_loops(self) -> list[tuple[list[int], str]]:
        """Fundamental loops of the joint graph: (joint indices, description)."""
        nb1 = len(self._names)
        parent: dict[int, tuple[int, int]] = {0: (-1, -1)}
        order = [0]
        adj: list[list[tuple[int, int]]] = [[] for _ in range(nb1)]
        for k, j in enumerate(self.joints):
            a, b = self._index[j.a], self._index[j.b]
            adj[a].append((b, k))
            adj[b].append((a, k))
        tree = set()
        i = 0
        while i < len(order):
            u = order[i]
            i += 1
            for v, k in adj[u]:
                if v not in parent:
                    parent[v] = (u, k)
                    tree.add(k)
                    order.append(v)
        if len(parent) != nb1:
            loose = [self._names[b] for b in range(nb1) if b not in parent]
            raise ModelError(f"bodies {loose} are not connected to the ground by joints")

        def path(u):
            out = [u]
            while parent[out[-1]][0] >= 0:
                out.append(parent[out[-1]][0])
            return out

        loops = []
        for k, j in enumerate(self.joints):
            if k in tree:
                continue
            a, b = self._index[j.a], self._index[j.b]
            pa_, pb_ = path(a), path(b)
            common = next(x for x in pa_ if x in pb_)
            chain = pa_[: pa_.index(common) + 1] + pb_[: pb_.index(common)][::-1]
            if 0 in chain:  # start the description at the frame
                i0 = chain.index(0)
                chain = chain[i0:] + chain[:i0]
            bodies = chain + [chain[0]]
            js = [k]
            for x in pa_[: pa_.index(common)]:
                js.append(parent[x][1])
            for x in pb_[: pb_.index(common)]:
                js.append(parent[x][1])
            desc = (
                " - ".join(self._names[x] for x in bodies)
                + " (joints "
                + ", ".join(self.joint_names[x] for x in sorted(js))
                + ")"
            )
            loops.append((js, desc))
        return loops

    def _loop_of_row(self, row: int) -> str:
        nr = self._nr
        if row >= self.m - 1:
            return "the crank driver"
        if row < 2 * nr:
            jname = self.rev_names[row // 2]
        else:
            jname = self.pri_names[(row - 2 * nr) // 2]
        k = self.joint_names.index(jname)
        names = [d for js, d in self._loops if k in js]
        return "; ".join(names) if names else f"joint {jname}"

    @property
    def dof(self) -> int:
        """Gruebler count ``3 n_bodies - 2 n_joints`` (1 for a valid drive)."""
        return 3 * len(self.bodies) - 2 * len(self.joints)

    @property
    def body_names(self) -> list[str]:
        """The moving bodies' names, in pose order (``"ground"`` not among them)."""
        return self._names[1:]

    def reference_pose(self) -> Array:
        """Poses of the drawing, shape (n_bodies, 3)."""
        return np.concatenate([self._origin[1:], np.zeros((len(self.bodies), 1))], axis=1)
