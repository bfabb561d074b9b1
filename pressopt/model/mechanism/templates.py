"""Parameterised press drives built on the general linkage solver.

* :class:`CrankSliderLinkage` — the offset crank–slider of MODEL.md, through the
  general solver (identical to :class:`~pressopt.model.mechanism.CrankSlider`).
* :class:`KnuckleJointDrive` — a knuckle-joint (toggle) drive: the crank pushes the
  knee of a toggle through a connecting rod; the toggle straightens near BDC.
* :class:`SixBarDrive` — a six-bar (Watt II) link drive: crank, coupler, a ternary
  lever pivoted on the frame, and a rod to the slide; the lever's swing reversal
  and the lever–rod toggle meet near BDC.

Each template has its own design variables (lengths and ground-point
coordinates, with bounds and units), defaults for a press of about 100 mm
stroke, and a ``build(x)`` that returns the :class:`~pressopt.model.mechanism.linkage.Mechanism`
for any design vector (complex-safe, so :func:`~pressopt.model.mechanism.linkage.sensitivities`
gives exact derivatives). Link masses follow the lengths: every link is a uniform
bar of a given mass per unit length (MODEL.md); the crank also carries the
flywheel inertia; the slide is a point mass at its pin.

Frame (MODEL.md): crank pivot O at the origin, ``y`` up, crank pin
``A = (r sin psi, r cos psi)``; the drawing of every template is made at ``psi = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..._typing import Array
from ...errors import AssemblyError, ModelError, shown
from ...units import G
from .linkage import (
    GROUND,
    Body,
    LinkageDynamics,
    LinkageKinematics,
    Mechanism,
    Prismatic,
    Revolute,
    sensitivities,
)

__all__ = [
    "TemplateVariable",
    "LinkageDrive",
    "CrankSliderLinkage",
    "KnuckleJointDrive",
    "SixBarDrive",
    "TEMPLATES",
    "template",
    "crank_slider",
    "knuckle_joint",
    "six_bar",
]


@dataclass(frozen=True)
class TemplateVariable:
    """A design variable of a drive template.

    Attributes
    ----------
    name : str
    value : float
        Default value [SI].
    lower, upper : float
        Bounds [SI].
    unit : str
        Unit for reports (``"mm"``, ``"deg"``); values are always SI inside.
    description : str
    """

    name: str
    value: float
    lower: float
    upper: float
    unit: str
    description: str


def _bar(p, q, density):
    """Mass [kg], centre [m] and centroidal inertia [kg m^2] of a uniform bar p-q."""
    dx, dy = q[0] - p[0], q[1] - p[1]
    length = np.sqrt(dx * dx + dy * dy)
    m = density * length
    return m, ((p[0] + q[0]) / 2, (p[1] + q[1]) / 2), m * length * length / 12


def _combine(parts):
    """Mass, centre and centroidal inertia of rigidly joined parts."""
    m = sum(p[0] for p in parts)
    if np.real(m) == 0:
        return m, None, sum(p[2] for p in parts)
    cx = sum(p[0] * p[1][0] for p in parts) / m
    cy = sum(p[0] * p[1][1] for p in parts) / m
    inertia = sum(p[2] + p[0] * ((p[1][0] - cx) ** 2 + (p[1][1] - cy) ** 2) for p in parts)
    return m, (cx, cy), inertia


def circle_intersection(p, rp, q, rq, side: float):
    """The point X with ``|X - p| = rp`` and ``|X - q| = rq`` [m] (complex-safe).

    ``side = +1`` takes the point to the left of the direction p -> q, ``-1`` the right.

    Raises
    ------
    AssemblyError
        The circles do not intersect.
    """
    dx, dy = q[0] - p[0], q[1] - p[1]
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    a = (rp * rp - rq * rq + d2) / (2 * d)
    h2 = rp * rp - a * a
    if np.real(h2) <= 0:
        raise AssemblyError(
            f"cannot assemble the drawing: links of {np.real(rp) * 1e3:.6g} mm and "
            f"{np.real(rq) * 1e3:.6g} mm cannot join points {np.real(d) * 1e3:.6g} mm apart"
        )
    h = np.sqrt(h2)
    ex, ey = dx / d, dy / d
    return (p[0] + a * ex - side * h * ey, p[1] + a * ey + side * h * ex)


class LinkageDrive:
    """A press drive template: design variables, a builder, and the drive interface.

    Parameters
    ----------
    **values : float
        Design variables by name [SI] (defaults: the class's ``VARIABLES``), and the
        options of the template (masses, friction, process load, gravity).

    Notes
    -----
    Values outside the bounds raise :class:`~pressopt.errors.ModelError`; the
    bounds are those the optimiser is allowed to explore.
    """

    VARIABLES: tuple[TemplateVariable, ...] = ()
    OPTIONS: dict = {}
    SLIDE_LINK: tuple[str, str, str] = ("rod", "A", "B")  # body, its other pin, slide pin

    def __init__(self, **values):
        names = [v.name for v in self.VARIABLES]
        unknown = set(values) - set(names) - set(self.OPTIONS)
        if unknown:
            raise ModelError(
                f"{type(self).__name__}: unknown parameters {sorted(unknown)}; design "
                f"variables: {names}; options: {sorted(self.OPTIONS)}"
            )
        x = []
        for v in self.VARIABLES:
            val = float(values.get(v.name, v.value))
            if not (np.isfinite(val) and v.lower <= val <= v.upper):
                raise ModelError(
                    f"{type(self).__name__}: {v.name} ({v.description}) must lie in "
                    f"[{v.lower:.6g}, {v.upper:.6g}] (SI; {v.unit} for reports), got {shown(val)}"
                )
            x.append(val)
        self.x = np.array(x)
        self.options = {k: values.get(k, d) for k, d in self.OPTIONS.items()}
        self._mech: Mechanism | None = None

    # ----- design space -------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        """Names of the design variables, in the order of the design vector ``x``."""
        return [v.name for v in self.VARIABLES]

    @property
    def bounds(self) -> tuple[Array, Array]:
        """Lower and upper bounds of the design variables [SI]."""
        return (
            np.array([v.lower for v in self.VARIABLES]),
            np.array([v.upper for v in self.VARIABLES]),
        )

    @property
    def units(self) -> list[str]:
        """Display unit of each design variable (``"mm"``, ``"deg"``), as :attr:`names`."""
        return [v.unit for v in self.VARIABLES]

    def with_(self, **changes) -> LinkageDrive:
        """A copy with some design variables or options changed.

        If this drive's mechanism has been solved, the copy's solution starts from it
        (see ``warm`` of :class:`~pressopt.model.mechanism.linkage.Mechanism`).
        """
        vals = dict(zip(self.names, self.x, strict=True)) | self.options | changes
        new = type(self)(**vals)
        if self._mech is not None and self._mech._nodes is not None:
            new._mech = new.build(new.x, warm=self._mech)
        return new

    def values(self, x=None) -> dict:
        """The design variables of ``x`` (default: this drive's) by name [SI]."""
        x = self.x if x is None else x
        return dict(zip(self.names, x, strict=True))

    def build(self, x=None, warm: Mechanism | None = None) -> Mechanism:
        """The mechanism of design ``x`` (default: this drive's); complex-safe.

        ``warm``: a solved mechanism of a nearby design whose solution seeds this one.
        """
        raise NotImplementedError

    @property
    def mechanism(self) -> Mechanism:
        """The mechanism of this drive's design, built on first use and kept."""
        if self._mech is None:
            self._mech = self.build(self.x)
        return self._mech

    # ----- the drive interface ------------------------------------------------------
    @property
    def stroke(self) -> float:
        """Slide stroke [m]."""
        return self.mechanism.stroke

    @property
    def psi_tdc(self) -> float:
        """Crank angle of TDC from the upward vertical [rad], in ``(-pi, pi]``."""
        return self.mechanism.psi_tdc

    @property
    def psi_bdc(self) -> float:
        """Crank angle of BDC from the upward vertical [rad], within a turn after ``psi_tdc``."""
        return self.mechanism.psi_bdc

    @property
    def theta_bdc(self) -> float:
        """Crank angle from TDC to BDC, the down-stroke angle [rad]."""
        return self.mechanism.theta_bdc

    @property
    def time_ratio(self) -> float:
        """Down-stroke angle / up-stroke angle [1]."""
        return self.mechanism.time_ratio

    def kinematics(self, theta, omega, order: int = 3) -> LinkageKinematics:
        """Slide motion at crank angles from TDC ``theta`` [rad], crank speed ``omega`` [rad/s].

        As :meth:`Mechanism.kinematics`, with ``pressure_angle`` (see
        :meth:`pressure_angle`) [rad] and ``crank_pin``, ``wrist_pin`` (the crank pin A
        and the slide pin) [m], shape (2, n), filled in as in
        :class:`~pressopt.model.mechanism.Kinematics`.
        """
        kin = self.mechanism.kinematics(theta, omega, order=order)
        m = kin.config.mechanism
        at = {n: j.at for n, j in zip(m.joint_names, m.joints, strict=True)}
        kin.pressure_angle = self.pressure_angle(kin)
        kin.crank_pin = kin.pin("crank", at["A"])
        kin.wrist_pin = kin.slide_point
        return kin

    def inverse_dynamics(self, theta, omega, psi_ddot=0.0, friction=True) -> LinkageDynamics:
        """Torque, reactions and powers (see :meth:`Mechanism.inverse_dynamics`)."""
        return self.mechanism.inverse_dynamics(theta, omega, psi_ddot, friction)

    def pressure_angle(self, kin: LinkageKinematics) -> Array:
        """Angle between the link that drives the slide and the slide axis [rad], (n,).

        The link from its other pin to the slide pin (``SLIDE_LINK``), against the
        vertical guide; complex-safe (for derivatives through ``outputs``).
        """
        body, j_from, j_to = self.SLIDE_LINK
        m = kin.config.mechanism
        at = {n: j.at for n, j in zip(m.joint_names, m.joints, strict=True)}
        p = kin.config.point(body, at[j_from])[0]
        q = kin.config.point(body, at[j_to])[0]
        dx, dy = q[0] - p[0], q[1] - p[1]
        return np.arcsin(np.sqrt(dx * dx) / np.sqrt(dx * dx + dy * dy))

    def sensitivities(self, theta, omega, outputs=None, friction=True):
        """Outputs and their exact derivatives with respect to the design variables.

        See :func:`~pressopt.model.mechanism.linkage.sensitivities`; derivative arrays have
        shape ``(n_variables,) + value.shape`` in the order of :attr:`names`.
        """
        return sensitivities(
            self.build,
            self.x,
            theta,
            omega,
            outputs=outputs,
            friction=friction,
            base=self.mechanism,
        )

    def __repr__(self) -> str:
        args = ", ".join(f"{n}={v:.6g}" for n, v in zip(self.names, self.x, strict=True))
        return f"{type(self).__name__}({args})"

    # helpers for subclasses
    def _pin(self, name):
        f = self.options.get("pin_friction") or {}
        mu, rad = f.get(name, f.get("*", (0.0, 0.0))) if isinstance(f, dict) else f
        return {"mu": mu, "radius": rad}


_COMMON_OPTIONS = {
    "slide_mass": 50.0,  # slide with punch and upper die [kg]
    "flywheel": 0.0,  # flywheel and shaft inertia about O [kg m^2]
    "pin_friction": None,  # (mu, radius) for every pin, or {joint: (mu, radius), "*": ...}
    "guide_mu": 0.0,  # slide guide Coulomb coefficient [1]
    "process": None,  # force(h) on the slide, or an object with .force(h)
    "gravity": G,
}


class CrankSliderLinkage(LinkageDrive):
    """The offset crank–slider of MODEL.md through the general linkage solver.

    Bodies ``crank`` (O–A), ``rod`` (A–B), ``slide`` (point mass at B); joints
    ``O`` (ground–crank), ``A`` (crank–rod), ``B`` (rod–slide), ``guide``
    (ground–slide, vertical, through B). Reactions: force of ``a`` on ``b``, so
    ``O``: frame on crank, ``A``: crank on rod, ``B``: rod on slide (as
    :mod:`pressopt.model.dynamics`).

    Options: ``crank_density``, ``rod_density`` [kg/m] (uniform bars whose masses
    follow r and l; defaults 60 and 40 kg/m), or ``crank_mass``/``rod_mass`` [kg]:
    fixed masses (uniform-bar centres and inertias), plus the common options
    (``slide_mass`` [kg], ``flywheel`` [kg m^2], ``pin_friction``, ``guide_mu``,
    ``process``, ``gravity``).
    """

    VARIABLES = (
        TemplateVariable("r", 0.05, 0.02, 0.2, "mm", "crank radius"),
        TemplateVariable("l", 0.2, 0.08, 1.0, "mm", "connecting-rod length"),
        TemplateVariable("e", 0.006, -0.05, 0.05, "mm", "offset of the slide line"),
    )
    OPTIONS = _COMMON_OPTIONS | {
        "crank_density": 60.0,
        "rod_density": 40.0,
        "crank_mass": None,
        "rod_mass": None,
    }

    def build(self, x=None, warm: Mechanism | None = None) -> Mechanism:
        """The crank–slider of design ``x = (r, l, e)`` [m] (default: this drive's).

        Drawn at ``psi = 0``; complex-safe. ``warm``: as :meth:`LinkageDrive.build`.

        Raises
        ------
        AssemblyError
            The design cannot assemble: ``l <= r + |e|``.
        """
        r, l, e = self.x if x is None else x
        if np.real(l) <= np.real(r) + abs(np.real(e)):
            raise AssemblyError(
                f"the crank-slider cannot assemble: l = {np.real(l) * 1e3:.6g} mm"
                f" must exceed r + |e| = {(np.real(r) + abs(np.real(e))) * 1e3:.6g}"
                " mm"
            )
        o = self.options
        O, A = (0.0, 0.0), (0.0 * r, r)
        B = (e, r + np.sqrt(l * l - e * e))
        mc = o["crank_mass"] if o["crank_mass"] is not None else o["crank_density"] * r
        mr = o["rod_mass"] if o["rod_mass"] is not None else o["rod_density"] * l
        bodies = [
            Body("crank", mass=mc, inertia=mc * r * r / 12 + o["flywheel"], com=(0.0 * r, r / 2)),
            Body(
                "rod", mass=mr, inertia=mr * l * l / 12, com=((A[0] + B[0]) / 2, (A[1] + B[1]) / 2)
            ),
            Body("slide", mass=o["slide_mass"], com=B),
        ]
        joints = [
            Revolute(GROUND, "crank", O, "O", **self._pin("O")),
            Revolute("crank", "rod", A, "A", **self._pin("A")),
            Revolute("rod", "slide", B, "B", **self._pin("B")),
            Prismatic(GROUND, "slide", B, (0.0, 1.0), "guide", mu=o["guide_mu"]),
        ]
        return Mechanism(
            bodies,
            joints,
            "crank",
            ("slide", B),
            psi_ref=0.0,
            process=o["process"],
            gravity=o["gravity"],
            name="crank-slider",
            warm=warm,
        )


class KnuckleJointDrive(LinkageDrive):
    """Knuckle-joint (toggle) drive.

    The crank O–A drives the knee K through the rod A–K; the upper toggle link
    G–K hangs from the frame pivot G, the lower toggle link K–S drives the slide S
    on the vertical line ``x = x_s``. Near BDC the toggle G–K–S straightens while
    the knee reverses, so the slide approaches BDC slowly.

    Joints: ``O``, ``A``, ``K`` (rod–upper), ``K2`` (upper–lower), ``G``, ``S``,
    ``guide``. Bodies: ``crank``, ``rod``, ``upper``, ``lower``, ``slide``.

    Defaults: 100.0 mm stroke, down-stroke 188 deg (time ratio 1.10); 10 mm above
    BDC the slide moves at 0.87 times the speed of a crank–slider of the same stroke
    (l / r = 4) and spends 1.37 times as long in the last 10 mm.

    Options: ``crank_density``, ``link_density`` [kg/m] (uniform bars), the common
    options, ``knee_side`` (+1/-1: assembly branch of the knee).
    """

    VARIABLES = (
        TemplateVariable("r", 0.0532, 0.02, 0.2, "mm", "crank radius"),
        TemplateVariable("l", 0.2018, 0.1, 1.0, "mm", "connecting-rod length (crank pin to knee)"),
        TemplateVariable("a", 0.1126, 0.05, 0.8, "mm", "upper toggle link length (G to knee)"),
        TemplateVariable("b", 0.2386, 0.05, 0.8, "mm", "lower toggle link length (knee to slide)"),
        TemplateVariable("x_g", 0.0936, -1.5, 1.5, "mm", "frame pivot G of the toggle, x"),
        TemplateVariable("y_g", 0.1775, -1.5, 1.5, "mm", "frame pivot G of the toggle, y"),
        TemplateVariable("x_s", 0.1119, -1.5, 1.5, "mm", "slide guide line x = x_s"),
    )
    OPTIONS = _COMMON_OPTIONS | {"crank_density": 60.0, "link_density": 40.0, "knee_side": -1.0}
    SLIDE_LINK = ("lower", "K2", "S")

    def build(self, x=None, warm: Mechanism | None = None) -> Mechanism:
        """The knuckle-joint drive of design ``x = (r, l, a, b, x_g, y_g, x_s)`` [m].

        Default: this drive's design. Drawn at ``psi = 0`` with the knee on the
        ``knee_side`` branch; complex-safe. ``warm``: as :meth:`LinkageDrive.build`.

        Raises
        ------
        AssemblyError
            The drawing cannot assemble: the rod and the upper toggle link cannot meet
            at the knee, or the lower toggle link cannot reach the slide line.
        """
        r, l, a, b, xg, yg, xs = self.x if x is None else x
        o = self.options
        O, A, Gp = (0.0, 0.0), (0.0 * r, r), (xg, yg)
        K = circle_intersection(A, l, Gp, a, o["knee_side"])
        dx = xs - K[0]
        if np.real(b) <= abs(np.real(dx)):
            raise AssemblyError(
                f"the lower toggle link b = {np.real(b) * 1e3:.6g} mm cannot "
                f"reach the slide line ({abs(np.real(dx)) * 1e3:.6g} mm away)"
            )
        S = (xs, K[1] - np.sqrt(b * b - dx * dx))
        rc, rl = o["crank_density"], o["link_density"]
        crank = _combine([_bar(O, A, rc), (0.0, (0.0, 0.0), o["flywheel"])])
        parts = {
            "crank": crank,
            "rod": _bar(A, K, rl),
            "upper": _bar(Gp, K, rl),
            "lower": _bar(K, S, rl),
        }
        bodies = [Body(n, mass=p[0], inertia=p[2], com=p[1]) for n, p in parts.items()]
        bodies.append(Body("slide", mass=o["slide_mass"], com=S))
        joints = [
            Revolute(GROUND, "crank", O, "O", **self._pin("O")),
            Revolute("crank", "rod", A, "A", **self._pin("A")),
            Revolute("rod", "upper", K, "K", **self._pin("K")),
            Revolute("upper", "lower", K, "K2", **self._pin("K2")),
            Revolute(GROUND, "upper", Gp, "G", **self._pin("G")),
            Revolute("lower", "slide", S, "S", **self._pin("S")),
            Prismatic(GROUND, "slide", S, (0.0, 1.0), "guide", mu=o["guide_mu"]),
        ]
        return Mechanism(
            bodies,
            joints,
            "crank",
            ("slide", S),
            psi_ref=0.0,
            process=o["process"],
            gravity=o["gravity"],
            name="knuckle-joint",
            warm=warm,
        )


class SixBarDrive(LinkageDrive):
    """Six-bar (Watt II) link drive.

    Crank O–A, coupler A–B, a ternary lever pivoted at the frame point G with the
    arms G–B (length ``g1``) and G–C (length ``g2``, turned by ``gamma`` from G–B,
    counter-clockwise), rod C–S, slide S on the line ``x = x_s``. The coupler
    drives the lever to and fro; near BDC the lever reverses while the arm G–C and
    the rod come into line, which slows the slide's approach to BDC.

    Joints: ``O``, ``A``, ``B``, ``G``, ``C``, ``S``, ``guide``. Bodies: ``crank``,
    ``coupler``, ``lever``, ``rod``, ``slide``.

    Defaults: 100.1 mm stroke, down-stroke 210 deg (time ratio 1.41); 10 mm above
    BDC the slide moves at 0.73 times the speed of a crank–slider of the same stroke
    (l / r = 4) and spends 1.29 times as long in the last 10 mm.

    Options: ``crank_density``, ``link_density`` [kg/m], the common options,
    ``lever_side`` (+1/-1: assembly branch of B).
    """

    VARIABLES = (
        TemplateVariable("r", 0.077, 0.02, 0.2, "mm", "crank radius"),
        TemplateVariable("l", 0.187, 0.1, 1.0, "mm", "coupler length (crank pin to lever)"),
        TemplateVariable("g1", 0.271, 0.05, 0.8, "mm", "lever arm G to B (coupler side)"),
        TemplateVariable("g2", 0.172, 0.05, 0.8, "mm", "lever arm G to C (rod side)"),
        TemplateVariable(
            "gamma", np.radians(-36.5), -np.pi, np.pi, "deg", "angle from arm GB to arm GC (CCW)"
        ),
        TemplateVariable("x_g", -0.187, -1.5, 1.5, "mm", "frame pivot G of the lever, x"),
        TemplateVariable("y_g", 0.146, -1.5, 1.5, "mm", "frame pivot G of the lever, y"),
        TemplateVariable("L", 0.291, 0.05, 1.0, "mm", "rod length (lever to slide)"),
        TemplateVariable("x_s", -0.067, -1.5, 1.5, "mm", "slide guide line x = x_s"),
    )
    OPTIONS = _COMMON_OPTIONS | {"crank_density": 60.0, "link_density": 40.0, "lever_side": -1.0}
    SLIDE_LINK = ("rod", "C", "S")

    def build(self, x=None, warm: Mechanism | None = None) -> Mechanism:
        """The six-bar drive of design ``x = (r, l, g1, g2, gamma, x_g, y_g, L, x_s)``.

        Lengths and coordinates [m], ``gamma`` [rad]; default: this drive's design.
        Drawn at ``psi = 0`` with B on the ``lever_side`` branch; complex-safe.
        ``warm``: as :meth:`LinkageDrive.build`.

        Raises
        ------
        AssemblyError
            The drawing cannot assemble: the coupler and the lever arm G–B cannot
            meet at B, or the rod cannot reach the slide line.
        """
        r, l, g1, g2, gamma, xg, yg, L, xs = self.x if x is None else x
        o = self.options
        O, A, Gp = (0.0, 0.0), (0.0 * r, r), (xg, yg)
        B = circle_intersection(A, l, Gp, g1, o["lever_side"])
        ux, uy = (B[0] - xg) / g1, (B[1] - yg) / g1
        cg, sg = np.cos(gamma), np.sin(gamma)
        C = (xg + g2 * (cg * ux - sg * uy), yg + g2 * (sg * ux + cg * uy))
        dx = xs - C[0]
        if np.real(L) <= abs(np.real(dx)):
            raise AssemblyError(
                f"the rod L = {np.real(L) * 1e3:.6g} mm cannot reach the slide "
                f"line ({abs(np.real(dx)) * 1e3:.6g} mm away)"
            )
        S = (xs, C[1] - np.sqrt(L * L - dx * dx))
        rc, rl = o["crank_density"], o["link_density"]
        parts = {
            "crank": _combine([_bar(O, A, rc), (0.0, (0.0, 0.0), o["flywheel"])]),
            "coupler": _bar(A, B, rl),
            "lever": _combine([_bar(Gp, B, rl), _bar(Gp, C, rl)]),
            "rod": _bar(C, S, rl),
        }
        bodies = [Body(n, mass=p[0], inertia=p[2], com=p[1]) for n, p in parts.items()]
        bodies.append(Body("slide", mass=o["slide_mass"], com=S))
        joints = [
            Revolute(GROUND, "crank", O, "O", **self._pin("O")),
            Revolute("crank", "coupler", A, "A", **self._pin("A")),
            Revolute("coupler", "lever", B, "B", **self._pin("B")),
            Revolute(GROUND, "lever", Gp, "G", **self._pin("G")),
            Revolute("lever", "rod", C, "C", **self._pin("C")),
            Revolute("rod", "slide", S, "S", **self._pin("S")),
            Prismatic(GROUND, "slide", S, (0.0, 1.0), "guide", mu=o["guide_mu"]),
        ]
        return Mechanism(
            bodies,
            joints,
            "crank",
            ("slide", S),
            psi_ref=0.0,
            process=o["process"],
            gravity=o["gravity"],
            name="six-bar",
            warm=warm,
        )


#: the templates by the ``kind`` a study names them with
TEMPLATES: dict[str, type[LinkageDrive]] = {
    "crank_slider": CrankSliderLinkage,
    "knuckle_joint": KnuckleJointDrive,
    "six_bar": SixBarDrive,
}


def template(kind: str, **values) -> LinkageDrive:
    """The drive template ``kind`` (a key of :data:`TEMPLATES`) with ``values`` [SI].

    Raises
    ------
    ModelError
        Unknown kind, unknown parameters or values out of bounds.
    """
    if kind not in TEMPLATES:
        raise ModelError(f"unknown linkage template {kind!r}; known: {sorted(TEMPLATES)}")
    return TEMPLATES[kind](**values)


def crank_slider(**values) -> CrankSliderLinkage:
    """Offset crank–slider template (defaults: the study's r = 50, l = 200, e = 6 mm)."""
    return CrankSliderLinkage(**values)


def knuckle_joint(**values) -> KnuckleJointDrive:
    """Knuckle-joint drive template (defaults: about 100 mm stroke)."""
    return KnuckleJointDrive(**values)


def six_bar(**values) -> SixBarDrive:
    """Six-bar link drive template (defaults: about 100 mm stroke)."""
    return SixBarDrive(**values)
