"""Physical parameters of the flexible-joint arm (DESIGN §1, Table 1).

All torques, angles, inertias and dampings are **link side**: a motor angle θ is
represented by φ = θ / n, a motor shaft torque by n times it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError

PER_JOINT_FIELDS = ("Im", "n", "Dm", "Dr", "DmC", "DrC", "k", "dn")
LINK_FIELDS = ("link_length", "link_mass", "link_com", "link_inertia")


def _tuple(values) -> tuple[float, ...]:
    return tuple(float(v) for v in np.atleast_1d(np.asarray(values, dtype=float)))


@dataclass(frozen=True)
class ArmParameters:
    """Immutable parameter set of an n-joint planar flexible-joint arm (§1).

    The default is the two-link arm of Table 1. Per-joint fields are tuples of
    length ``num_joints``.
    """

    #: rotor inertia of motor i about its shaft [kg m²] (Table 1 Im).
    Im: tuple[float, ...] = (2.45e-4, 7.62e-5)
    #: harmonic-drive gear ratio of joint i [-] (Table 1 n).
    n: tuple[float, ...] = (161.0, 121.0)
    #: motor viscous damping, link side [N m s/rad] (Table 1 Dm).
    Dm: tuple[float, ...] = (15.88, 6.52)
    #: link viscous friction [N m s/rad] (Table 1 Dr).
    Dr: tuple[float, ...] = (15.88, 6.52)
    #: motor Coulomb friction, link side [N m] (Table 1 DmC).
    DmC: tuple[float, ...] = (9.53, 8.48)
    #: link Coulomb friction [N m] (Table 1 DrC).
    DrC: tuple[float, ...] = (18.39, 8.66)
    #: gear (joint) stiffness [N m/rad] (Table 1 k).
    k: tuple[float, ...] = (10000.0, 3000.0)
    #: gear (joint) damping [N m s/rad] (Table 1 d_n, printed "Nm/rad").
    dn: tuple[float, ...] = (15.88, 6.52)
    #: distance from joint i to joint i+1 (last: to the link tip) [m].
    link_length: tuple[float, ...] = (0.4, 0.4)
    #: link mass [kg]. Link 2's 2.5 kg gives R = m2 l1 lc2 = 0.2 (§1).
    link_mass: tuple[float, ...] = (5.0, 2.5)
    #: distance of the link's centre of mass from its joint, along the link [m].
    link_com: tuple[float, ...] = (0.2, 0.2)
    #: link inertia about its centre of mass, axis of rotation [kg m²].
    link_inertia: tuple[float, ...] = (1.61, 0.32)
    #: Coulomb friction on (smoothed as DC·tanh(v/ε)); off leaves viscous terms only.
    friction: bool = True
    #: Coulomb smoothing velocity ε [rad/s].
    coulomb_velocity: float = 0.01
    #: gravity on (along ``gravity_vector``; the generated arm's joint axes are horizontal, so
    #: it then moves in a vertical plane); off: G = 0.
    gravity: bool = False
    #: symmetric torque limit per joint, link side [N m] (inf: none).
    torque_limit: tuple[float, ...] = (math.inf, math.inf)
    #: gravity acceleration in the world frame when ``gravity`` is on [m/s²] (world −z).
    gravity_vector: tuple[float, float, float] = (0.0, 0.0, -9.81)
    #: the arm's rigid URDF (base welded, other joints locked: ``urdf_arm.FlexibleArm.rigid_urdf``),
    #: or "" for the arm generated from the link fields (``arm_plant.arm_urdf``). When set, the
    #: links' inertia comes from it and the link fields only describe it (DESIGN §10).
    rigid_urdf: str = ""
    #: the rigid URDF's joints that are controlled, in order (with ``rigid_urdf``).
    joint_names: tuple[str, ...] = ()

    def __post_init__(self):
        for name in PER_JOINT_FIELDS + LINK_FIELDS + ("torque_limit",):
            object.__setattr__(self, name, _tuple(getattr(self, name)))
        g = tuple(float(v) for v in np.atleast_1d(np.asarray(self.gravity_vector, dtype=float)).ravel())
        if len(g) != 3 or not all(math.isfinite(v) for v in g):
            raise UserInputError(f"plant.gravity_vector = {list(g)}: must be 3 finite numbers [m/s², world frame]")
        object.__setattr__(self, "gravity_vector", g)
        object.__setattr__(self, "joint_names", tuple(str(j) for j in self.joint_names))
        nj = len(self.Im)
        if self.rigid_urdf and len(self.joint_names) != nj:
            raise UserInputError(f"ArmParameters: rigid_urdf needs {nj} joint_names, got {len(self.joint_names)}")
        for name in PER_JOINT_FIELDS + LINK_FIELDS + ("torque_limit",):
            if len(getattr(self, name)) != nj:
                raise UserInputError(
                    f"plant.{name} has {len(getattr(self, name))} values; the arm has "
                    f"{nj} joints (from plant.Im), so it needs {nj}")
        for name in ("Im", "n", "k", "link_mass", "torque_limit"):
            if any(not (v > 0) for v in getattr(self, name)):
                raise UserInputError(f"plant.{name} = {list(getattr(self, name))}: every value must be > 0")
        for name in ("Dm", "Dr", "DmC", "DrC", "dn", "link_length", "link_com", "link_inertia"):
            if any(not (v >= 0) or not math.isfinite(v) for v in getattr(self, name)):
                raise UserInputError(f"plant.{name} = {list(getattr(self, name))}: every value must be finite and >= 0")
        if not (self.coulomb_velocity > 0 and math.isfinite(self.coulomb_velocity)):
            raise UserInputError(f"plant.coulomb_velocity = {self.coulomb_velocity}: must be > 0 [rad/s]")
        if nj == 2 and not self.rigid_urdf and not (self.Mr1 * self.Mr2 - self.R ** 2 > 0):
            raise UserInputError("plant: Mr1·Mr2 must exceed R² for a positive definite mass matrix")

    # --- derived quantities -------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self.Im)

    @property
    def Jm(self) -> np.ndarray:
        """Reflected motor inertias n_i² Im_i on the link side [kg m²] (§1)."""
        return np.asarray(self.n) ** 2 * np.asarray(self.Im)

    @property
    def Mr1(self) -> float:
        """Table 1 Mr1 = I1 + m1 lc1² + m2 l1² (two-link arm) [kg m²]."""
        self._require_two_links("Mr1")
        I, m, lc, l = self.link_inertia, self.link_mass, self.link_com, self.link_length
        return I[0] + m[0] * lc[0] ** 2 + m[1] * l[0] ** 2

    @property
    def Mr2(self) -> float:
        """Table 1 Mr2 = I2 + m2 lc2² [kg m²]."""
        self._require_two_links("Mr2")
        return self.link_inertia[1] + self.link_mass[1] * self.link_com[1] ** 2

    @property
    def R(self) -> float:
        """Table 1 R = m2 l1 lc2 [kg m²]."""
        self._require_two_links("R")
        return self.link_mass[1] * self.link_length[0] * self.link_com[1]

    def _require_two_links(self, name):
        if self.num_joints != 2:
            raise UserInputError(f"plant.{name} is defined for the two-link arm only; this arm has {self.num_joints} joints")

    def vector(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=float)

    def replace(self, **changes) -> "ArmParameters":
        return dataclasses.replace(self, **changes)

    @classmethod
    def table1(cls, Mr1=2.21, Mr2=0.42, R=0.2, l1=0.4, lc1=0.2, m1=5.0, lc2=0.2, l2=0.4, **others):
        """The two-link arm from Table 1's inertial parameters (§1 geometry).

        Mr1, Mr2, R fix link 2's mass m2 = R/(l1 lc2), its inertia I2 = Mr2 − m2 lc2², and
        link 1's inertia I1 = Mr1 − m2 l1² − m1 lc1²; l1, lc1, m1, lc2 are free geometric
        choices that only matter for gravity (m1, lc1) and drawing.
        """
        for name, v in dict(Mr1=Mr1, Mr2=Mr2, R=R, l1=l1, lc2=lc2, m1=m1).items():
            if not (v > 0):
                raise UserInputError(f"plant.{name} = {v}: must be > 0")
        try:
            m2 = R / (l1 * lc2)
            I2 = Mr2 - m2 * lc2 ** 2
            I1 = Mr1 - m2 * l1 ** 2 - m1 * lc1 ** 2
        except (OverflowError, ZeroDivisionError):
            I1 = I2 = m2 = math.nan
        if not all(math.isfinite(v) for v in (m2, I1, I2)):
            raise UserInputError(f"plant: the link masses and inertias implied by Mr1 = {Mr1:g}, Mr2 = {Mr2:g}, "
                                 f"R = {R:g}, l1 = {l1:g}, lc1 = {lc1:g}, lc2 = {lc2:g}, m1 = {m1:g} are not finite "
                                 "numbers (a value far out of range)")
        if I2 < 0:
            raise UserInputError(f"plant: Mr2 = {Mr2} is below m2·lc2² = {m2 * lc2 ** 2:g} implied by R, l1, lc2")
        if I1 < 0:
            raise UserInputError(f"plant: Mr1 = {Mr1} is below m2·l1² + m1·lc1² = {Mr1 - I1:g} implied by R, l1, lc1, lc2, m1")
        return cls(link_length=(l1, l2), link_mass=(m1, m2), link_com=(lc1, lc2),
                   link_inertia=(I1, I2), **others)


def mass_matrix_table1(params: ArmParameters, q2: float) -> np.ndarray:
    """The link mass matrix M(q) of §1 for the two-link arm."""
    c = math.cos(q2)
    return np.array([[params.Mr1 + params.Mr2 + 2 * params.R * c, params.Mr2 + params.R * c],
                     [params.Mr2 + params.R * c, params.Mr2]])
