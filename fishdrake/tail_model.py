"""The tail as a multibody model: design parameters, mass split and the URDF writer.

``urdf/fish_tail.urdf`` is ``make_tail_urdf(TailDesign())``: the built tail of Table 4.1.
Any link count and lengths give the same structure, for the design studies.

Frames: the base ``tail_base`` is welded to the world (the rig). Link i's frame sits on
joint i with +x along the link; joint i+1 is at (L_i, 0, 0). Joints turn about +z
(vertical), so the tail swings in the world x–y plane with +x from head to tail.

Mass split (Table 4.1's 1.1876 kg total; the thesis does not split it): servo 1 rides on
the base, servo i+1 on the distal end of link i (82 g each, centred on its joint); the
caudal fin is a Visijet M3 Crystal plate (1.02 g/cm³) on the last link; the rest — the
printed shells, sealing gel and cables — is spread over the links in proportion to length.
The fin's chord and thickness and the links' height are not in the thesis either; they
are ``TailDesign`` fields with stated defaults.
"""

from dataclasses import dataclass
import pathlib
from importlib import resources

import numpy as np

from fishdrake import servo
from fishdrake.tail_design import (CAUDAL_FIN_WIDTH_M, DEFAULT_LINK_LENGTHS_M, PRINT_DENSITY_KG_M3,
                                   TOTAL_MASS_KG)


@dataclass
class TailDesign:
    """The tail's design parameters (SI): link lengths, the link shells' height and width, the fin's
    width, chord and thickness, the total and servo masses, the print's density, the joint,
    effort and velocity limits and the motor line's slope as joint damping; the mass split and
    the URDF follow from them. Fields the thesis leaves open say so in their comments."""
    link_lengths_m: tuple = DEFAULT_LINK_LENGTHS_M  # Table 4.1
    link_height_m: float = 0.05  # vertical extent of a link shell (thesis silent)
    link_width_m: float = 0.034  # lateral thickness: the XM430's 34 mm
    fin_width_m: float = CAUDAL_FIN_WIDTH_M  # vertical span of the caudal fin, Table 4.1
    fin_chord_m: float = 0.05  # streamwise length of the fin on the last link (thesis silent)
    fin_thickness_m: float = 0.003  # printed plate (thesis silent)
    total_mass_kg: float = TOTAL_MASS_KG  # Table 4.1
    servo_mass_kg: float = servo.SERVO_MASS_KG
    material_density_kg_m3: float = PRINT_DENSITY_KG_M3
    joint_limit_rad: float = np.pi / 2  # links would collide beyond ±90°
    effort_limit_nm: float = servo.STALL_TORQUE_NM  # 4.1 N·m stall at 12 V
    velocity_limit_rad_s: float = servo.NO_LOAD_SPEED_RAD_S  # 46 rpm at 12 V
    # The motor's torque–speed slope τ_stall/ω_no_load, modelled as joint damping so that
    # Drake's discrete solver treats it implicitly (see fishdrake.controllers.ServoPid).
    joint_damping_nm_s: float = servo.STALL_TORQUE_NM / servo.NO_LOAD_SPEED_RAD_S

    def __post_init__(self):
        lengths = np.asarray(self.link_lengths_m, dtype=float).ravel()
        if lengths.size < 1:
            raise ValueError("a tail needs at least one link")
        for i, length in enumerate(lengths):
            if not np.isfinite(length) or length <= 0:
                raise ValueError(f"link {i + 1} length {length!r} m must be finite and > 0")
        self.link_lengths_m = tuple(float(v) for v in lengths)
        if self.fin_chord_m > lengths[-1]:
            raise ValueError(f"fin_chord_m = {self.fin_chord_m} m is longer than the last link "
                             f"({lengths[-1]} m)")
        if self.shell_mass_kg <= 0:
            raise ValueError(
                f"total_mass_kg = {self.total_mass_kg} kg leaves no mass for the links after "
                f"{self.num_links} servos and the fin ({self.num_links * self.servo_mass_kg + self.fin_mass_kg:.4f} kg)")

    @property
    def num_links(self):
        return len(self.link_lengths_m)

    @property
    def fin_mass_kg(self):
        return self.material_density_kg_m3 * self.fin_width_m * self.fin_chord_m * self.fin_thickness_m

    @property
    def shell_mass_kg(self):
        return self.total_mass_kg - self.num_links * self.servo_mass_kg - self.fin_mass_kg

    def link_mass_parts(self, i):
        """[(mass, center p_LoCm in the link frame, half extents of its box)] of link i (0-based)."""
        lengths = np.asarray(self.link_lengths_m)
        length = lengths[i]
        shell = self.shell_mass_kg * length / lengths.sum()
        parts = [(shell, np.array([length / 2, 0, 0]),
                  np.array([length, self.link_width_m, self.link_height_m]) / 2)]
        if i + 1 < self.num_links:  # the next joint's servo rides on this link's end
            parts.append((self.servo_mass_kg, np.array([length, 0, 0]),
                          np.array([servo.SERVO_LENGTH_M, 0.034, 0.0285]) / 2))
        if i + 1 == self.num_links:
            parts.append((self.fin_mass_kg, np.array([length - self.fin_chord_m / 2, 0, 0]),
                          np.array([self.fin_chord_m, self.fin_thickness_m, self.fin_width_m]) / 2))
        return parts

    def link_inertial(self, i):
        """(mass, p_LoLcm, I_Lcm 3×3) of link i by the parallel-axis theorem over its parts."""
        parts = self.link_mass_parts(i)
        mass = sum(m for m, _, _ in parts)
        com = sum(m * c for m, c, _ in parts) / mass
        inertia = np.zeros((3, 3))
        for m, c, half in parts:
            a, b, h = 2 * half
            box = m / 12.0 * np.diag([b**2 + h**2, a**2 + h**2, a**2 + b**2])
            r = c - com
            inertia += box + m * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
        return mass, com, inertia


def link_name(i):
    """The URDF name of link ``i`` (0-based): ``link_{i+1}``."""
    return f"link_{i + 1}"


def joint_name(i):
    """The URDF name of joint ``i`` (0-based): ``joint_{i+1}``."""
    return f"joint_{i + 1}"


def _fmt(values):
    return " ".join(f"{v:.9g}" for v in np.atleast_1d(values))


def make_tail_urdf(design=None):
    """The URDF text of ``design`` (default: the built tail of Table 4.1)."""
    design = TailDesign() if design is None else design
    n = design.num_links
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by fishdrake.tail_model.make_tail_urdf; do not edit by hand. -->",
        '<robot name="fish_tail">',
        '  <material name="shell"><color rgba="0.75 0.85 0.95 0.8"/></material>',
        '  <material name="servo"><color rgba="0.15 0.15 0.15 1"/></material>',
        '  <material name="fin"><color rgba="0.95 0.55 0.15 0.9"/></material>',
        '  <link name="tail_base">',
        # Servo 1 rides on the welded base; its mass completes Table 4.1's total.
        f'    <inertial><origin xyz="{-servo.SERVO_LENGTH_M / 2:.6g} 0 0"/><mass value="{design.servo_mass_kg:.6g}"/>'
        '<inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>',
        f'    <visual><origin xyz="{-servo.SERVO_LENGTH_M / 2:.6g} 0 0"/>'
        f'<geometry><box size="{servo.SERVO_LENGTH_M:.6g} 0.034 0.0285"/></geometry><material name="servo"/></visual>',
        f'    <visual><origin xyz="-0.06 0 0"/><geometry><box size="0.03 0.06 {design.link_height_m * 1.6:.6g}"/></geometry>'
        '<material name="shell"/></visual>',
        "  </link>",
    ]
    parent, parent_length = "tail_base", 0.0
    for i in range(n):
        length = design.link_lengths_m[i]
        mass, com, inertia = design.link_inertial(i)
        lines += [
            f'  <link name="{link_name(i)}">',
            f'    <inertial><origin xyz="{_fmt(com)}"/><mass value="{mass:.9g}"/>'
            f'<inertia ixx="{inertia[0, 0]:.9g}" ixy="{inertia[0, 1]:.9g}" ixz="{inertia[0, 2]:.9g}" '
            f'iyy="{inertia[1, 1]:.9g}" iyz="{inertia[1, 2]:.9g}" izz="{inertia[2, 2]:.9g}"/></inertial>',
            f'    <visual><origin xyz="{length / 2:.6g} 0 0"/><geometry><box size="{length:.6g} '
            f'{design.link_width_m * (1 - 0.3 * i / max(n, 1)):.6g} {design.link_height_m * (1 - 0.25 * i / max(n, 1)):.6g}"/>'
            '</geometry><material name="shell"/></visual>',
            '    <visual><geometry><cylinder radius="0.012" length="0.04"/></geometry><material name="servo"/></visual>',
        ]
        if i + 1 < n:
            lines.append(f'    <visual><origin xyz="{length:.6g} 0 0"/><geometry><box size="{servo.SERVO_LENGTH_M:.6g} '
                         '0.034 0.0285"/></geometry><material name="servo"/></visual>')
        else:
            lines.append(f'    <visual><origin xyz="{length - design.fin_chord_m / 2:.6g} 0 0"/><geometry><box size="'
                         f'{design.fin_chord_m:.6g} {design.fin_thickness_m:.6g} {design.fin_width_m:.6g}"/></geometry>'
                         '<material name="fin"/></visual>')
        lines.append("  </link>")
        lines += [
            f'  <joint name="{joint_name(i)}" type="revolute">',
            f'    <parent link="{parent}"/><child link="{link_name(i)}"/>',
            f'    <origin xyz="{parent_length:.6g} 0 0"/><axis xyz="0 0 1"/>',
            f'    <limit lower="{-design.joint_limit_rad:.6g}" upper="{design.joint_limit_rad:.6g}" '
            f'effort="{design.effort_limit_nm:.6g}" velocity="{design.velocity_limit_rad_s:.6g}"/>',
            f'    <dynamics damping="{design.joint_damping_nm_s:.6g}"/>',
            "  </joint>",
            f'  <transmission type="SimpleTransmission" name="{joint_name(i)}_transmission">',
            f'    <actuator name="{joint_name(i)}_servo"/><joint name="{joint_name(i)}"/>'
            "<mechanicalReduction>1</mechanicalReduction>",
            "  </transmission>",
        ]
        parent, parent_length = link_name(i), length
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def default_urdf_path():
    """Path of the shipped ``fish_tail.urdf`` (works from a wheel and from a checkout)."""
    try:  # an installed wheel carries urdf/ as the package fishdrake.urdf
        return str(resources.files("fishdrake.urdf").joinpath("fish_tail.urdf"))
    except ModuleNotFoundError:  # a source checkout on sys.path: urdf/ sits beside fishdrake/
        return str(pathlib.Path(__file__).resolve().parent.parent / "urdf" / "fish_tail.urdf")


if __name__ == "__main__":  # regenerate the committed model: python -m fishdrake.tail_model
    path = pathlib.Path(__file__).resolve().parent.parent / "urdf" / "fish_tail.urdf"
    from fishdrake.atomic_io import write_text_atomic
    write_text_atomic(path, make_tail_urdf())
    print(f"wrote {path}")


def linear_momentum(design, q, v):
    """The planar chain's linear momentum P = Σ m_i v_Cm,i (x, y) in W [kg·m/s] for joint
    angles ``q`` and rates ``v`` of shape (..., N): links turn about z from the rig's
    origin, link i's centre of mass at ``link_inertial(i)``'s p_LoLcm along its axis."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    heading = np.cumsum(q, axis=-1)
    rate = np.cumsum(v, axis=-1)
    px = np.zeros(q.shape[:-1])
    py = np.zeros(q.shape[:-1])
    origin_vx = np.zeros(q.shape[:-1])
    origin_vy = np.zeros(q.shape[:-1])
    for i, length in enumerate(design.link_lengths_m):
        mass, com, _ = design.link_inertial(i)
        c, s = np.cos(heading[..., i]), np.sin(heading[..., i])
        px += mass * (origin_vx - rate[..., i] * (com[0] * s + com[1] * c))
        py += mass * (origin_vy + rate[..., i] * (com[0] * c - com[1] * s))
        origin_vx = origin_vx - rate[..., i] * length * s
        origin_vy = origin_vy + rate[..., i] * length * c
    return np.stack([px, py], axis=-1)


def base_inertial(design):
    """(mass [kg], centre of mass (x, y) in the rig frame [m]) of ``tail_base``: servo 1,
    which rides on the base (``make_tail_urdf``)."""
    return design.servo_mass_kg, np.array([-servo.SERVO_LENGTH_M / 2, 0.0])


def first_moment(design, q):
    """Σ m·p_Cm (x, y) [kg·m] of the whole tail (its base and links) about joint 1 in the
    rig frame, for joint angles ``q`` (..., N): the tail's mass times its centre of mass."""
    q = np.asarray(q, dtype=float)
    heading = np.cumsum(q, axis=-1)
    base_mass, base_com = base_inertial(design)
    sx = np.full(q.shape[:-1], base_mass * base_com[0])
    sy = np.full(q.shape[:-1], base_mass * base_com[1])
    ox = np.zeros(q.shape[:-1])
    oy = np.zeros(q.shape[:-1])
    for i, length in enumerate(design.link_lengths_m):
        mass, com, _ = design.link_inertial(i)
        c, s = np.cos(heading[..., i]), np.sin(heading[..., i])
        sx += mass * (ox + com[0] * c - com[1] * s)
        sy += mass * (oy + com[0] * s + com[1] * c)
        ox, oy = ox + length * c, oy + length * s
    return np.stack([sx, sy], axis=-1)


def moving_base_momentum(design, q, v, base_velocity, base_rate):
    """The whole tail's linear momentum (x, y) in rig axes [kg·m/s] when the rig itself
    moves: joint 1 at ``base_velocity`` (..., 2) in rig axes [m/s], the rig turning at
    ``base_rate`` (...) [rad/s]. Every point p moves at V_o + r ẑ × p + its motion in the
    rig, so P = ``linear_momentum`` + M·V_o + r ẑ × S (M the tail's mass with its base,
    S its ``first_moment``)."""
    base_velocity = np.asarray(base_velocity, dtype=float)
    rate = np.asarray(base_rate, dtype=float)
    mass = base_inertial(design)[0] + sum(design.link_inertial(i)[0] for i in range(design.num_links))
    moment = first_moment(design, q)
    relative = linear_momentum(design, q, v)
    return np.stack([relative[..., 0] + mass * base_velocity[..., 0] - rate * moment[..., 1],
                     relative[..., 1] + mass * base_velocity[..., 1] + rate * moment[..., 0]], axis=-1)
