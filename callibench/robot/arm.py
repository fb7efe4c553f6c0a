"""The built-in UR5e-class arm: MJCF generated from Universal Robots' published DH
kinematics, limits from the UR5e technical specifications, and an arm description
(:class:`ArmSpec`) shared with arms loaded from mujoco-menagerie.

Sources of the numbers (units: m, kg, rad, rad/s, N m in this module; MuJoCo's SI units):

* DH parameters ``a``, ``d``, ``alpha`` and the link masses and centres of mass:
  Universal Robots, "DH Parameters for calculations of kinematics and dynamics"
  (universal-robots.com, article on UR e-Series; UR5e row): d1 = 0.1625, a2 = -0.425,
  a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 m; alpha = (pi/2, 0, 0, pi/2, -pi/2, 0).
* Joint ranges: UR5e technical specifications (e-Series datasheet), "working range
  +-360 deg" on all six joints. The elbow is limited to +-pi as in Universal Robots'
  own ROS description (Universal_Robots_ROS2_Description, ``config/ur5e/joint_limits.yaml``):
  beyond +-pi the forearm runs into the upper arm.
* Joint speed: UR5e technical specifications, "maximum speed 180 deg/s" on every joint,
  i.e. pi rad/s.
* Joint torque limits (actuator force range): UR5e user manual, joint sizes: base,
  shoulder and elbow (size 3) 150 N m, wrists (size 1) 28 N m.
* Servo gains and armature: mujoco-menagerie's ``universal_robots_ur5e`` model uses
  kp = 2000 N m/rad, kv = 400 N m s/rad (size 3) and kp = 500, kv = 100 (size 1), and
  armature 0.1 kg m^2 (rotor inertia reflected through the gearbox); the built-in arm
  uses the same numbers so both arms behave alike under the same controller.
* Link inertia tensors are not published with the DH table; each link is given the
  inertia of a solid sphere of radius 0.06 m of the link's mass about its centre of
  mass (an approximation; joint-space tracking is dominated by the armature).

Geometry is simple capsules (visual only: every geom has contype = conaffinity = 0,
because the particle simulator owns brush-paper contact and the arm is not meant to
touch anything).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = [
    "UR5E_DH",
    "ArmSpec",
    "UR5E_SPEC",
    "dh_forward",
    "builtin_ur5e_mjcf",
    "BUILTIN_NAME",
]

BUILTIN_NAME = "builtin:ur5e-dh"

# (a [m], d [m], alpha [rad]) per joint, standard DH, Universal Robots' published UR5e table.
UR5E_DH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.1625, np.pi / 2),
    (-0.425, 0.0, 0.0),
    (-0.3922, 0.0, 0.0),
    (0.0, 0.1333, np.pi / 2),
    (0.0, 0.0997, -np.pi / 2),
    (0.0, 0.0996, 0.0),
)
# Link masses (kg) and centres of mass (m, in DH frame i), same UR article.
UR5E_MASS = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
UR5E_COM = (
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class ArmSpec:
    """What the controller needs to know about an arm.

    Attributes:
        name: ``builtin:ur5e-dh`` or ``menagerie:<model dir>``.
        joint_names: the arm's hinge joints, base to flange.
        lower, upper: joint position limits (n,), rad.
        vel_limit: joint speed limits (n,), rad/s.
        torque_limit: actuator force range (n,), N m.
        kp: position servo stiffness (n,), N m/rad.
        kv: position servo damping (n,), N m s/rad.
        flange_site: name of the MuJoCo site the tool is attached to (its +z points out of the flange).
        sources: where each number came from (free text, for the report).
    """

    name: str
    joint_names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    vel_limit: tuple[float, ...]
    torque_limit: tuple[float, ...]
    kp: tuple[float, ...]
    kv: tuple[float, ...]
    flange_site: str
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


UR5E_SPEC = ArmSpec(
    name=BUILTIN_NAME,
    joint_names=JOINT_NAMES,
    lower=(-_TWO_PI, -_TWO_PI, -np.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI),
    upper=(_TWO_PI, _TWO_PI, np.pi, _TWO_PI, _TWO_PI, _TWO_PI),
    vel_limit=(np.pi,) * 6,
    torque_limit=(150.0, 150.0, 150.0, 28.0, 28.0, 28.0),
    kp=(2000.0, 2000.0, 2000.0, 500.0, 500.0, 500.0),
    kv=(400.0, 400.0, 400.0, 100.0, 100.0, 100.0),
    flange_site="flange",
    sources={
        "kinematics": "Universal Robots, DH parameters for calculations of kinematics and dynamics (UR5e)",
        "joint_ranges": "UR5e technical specifications (+-360 deg); elbow +-180 deg per Universal_Robots_ROS2_Description joint_limits.yaml",
        "joint_speeds": "UR5e technical specifications (180 deg/s all joints)",
        "torques": "UR5e user manual (size 3: 150 N m, size 1: 28 N m)",
        "gains": "mujoco-menagerie universal_robots_ur5e (kp 2000/500 N m/rad, kv 400/100 N m s/rad)",
        "masses": "Universal Robots DH article (UR5e masses and centres of mass); inertia approximated",
    },
)


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def dh_forward(q: np.ndarray, dh: tuple[tuple[float, float, float], ...] = UR5E_DH) -> np.ndarray:
    """Closed-form standard-DH forward kinematics: the flange pose (4, 4) in the base frame (m).

    T = prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), q (6,) rad.
    """
    q = np.asarray(q, dtype=np.float64)
    T = np.eye(4)
    for qi, (a, d, alpha) in zip(q, dh):
        ct, st = np.cos(qi), np.sin(qi)
        ca, sa = np.cos(alpha), np.sin(alpha)
        A = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ A
    return T


def _quat_wxyz(R: np.ndarray) -> str:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return f"{w:.17g} {x:.17g} {y:.17g} {z:.17g}"


def _vec(v: np.ndarray) -> str:
    return " ".join(f"{float(x):.17g}" for x in v)


def builtin_ur5e_mjcf(spec: ArmSpec = UR5E_SPEC) -> str:
    """The built-in arm as an MJCF string (base body ``base`` at the world origin, z up).

    Body i carries hinge joint i about its local z axis at its origin, which is DH frame
    i-1; the fixed offset to body i+1 is Tz(d_i) Tx(a_i) Rx(alpha_i), so the chain
    reproduces :func:`dh_forward` exactly. Site ``flange`` is DH frame 6 (the tool flange,
    +z out of the flange). Bodies have ``gravcomp="1"``: the UR controller compensates
    gravity in its joint servos, which a position servo alone does not.
    """
    radius = (0.06, 0.054, 0.045, 0.04, 0.04, 0.035)
    lines = [
        '<mujoco model="ur5e_dh">',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option integrator="implicitfast"/>',
        "  <default>",
        '    <geom type="capsule" contype="0" conaffinity="0" rgba="0.49 0.68 0.8 1" group="1"/>',
        '    <joint type="hinge" axis="0 0 1" armature="0.1" damping="0"/>',
        "  </default>",
        "  <worldbody>",
        '    <body name="base" pos="0 0 0">',
        '      <geom type="cylinder" size="0.075 0.04" pos="0 0 0.04" rgba="0.2 0.2 0.2 1"/>',
    ]
    indent = "    "
    close = ["    </body>"]
    pos, quat = np.zeros(3), np.eye(3)
    for i, ((a, d, alpha), name) in enumerate(zip(UR5E_DH, spec.joint_names)):
        indent += "  "
        m = UR5E_MASS[i]
        # Centre of mass: given in DH frame i, which sits at the offset below in body i.
        off_R = _rx(alpha)
        off_p = np.array([a, 0.0, d])
        com = off_p + off_R @ np.asarray(UR5E_COM[i])
        inertia = 0.4 * m * 0.06**2
        lines += [
            f'{indent}<body name="link{i + 1}" pos="{_vec(pos)}" quat="{_quat_wxyz(quat)}" gravcomp="1">',
            f'{indent}  <joint name="{name}" range="{spec.lower[i]:.17g} {spec.upper[i]:.17g}"/>',
            f'{indent}  <inertial pos="{_vec(com)}" mass="{m}" diaginertia="{inertia:.9g} {inertia:.9g} {inertia:.9g}"/>',
        ]
        r = radius[i]
        # Capsules along the two legs of the DH offset (z by d, then x by a).
        if abs(d) > 1e-9:
            lines.append(f'{indent}  <geom size="{r}" fromto="0 0 0 0 0 {d:.17g}"/>')
        if abs(a) > 1e-9:
            lines.append(f'{indent}  <geom size="{r}" fromto="0 0 {d:.17g} {a:.17g} 0 {d:.17g}"/>')
        if abs(d) <= 1e-9 and abs(a) <= 1e-9:
            lines.append(f'{indent}  <geom type="sphere" size="{r}"/>')
        pos, quat = off_p, off_R
        close.insert(0, f"{indent}</body>")
    lines.append(f'{indent}  <site name="{spec.flange_site}" pos="{_vec(pos)}" quat="{_quat_wxyz(quat)}" size="0.005"/>')
    lines += close
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines) + "\n"
