"""HMan kinematics: the H-shaped cable differential between motor space and the finger frame.

One cable loops over both motor pulleys; the carriage position is (``docs/conventions.md``)

    p = J q,   J = (r/2) [[1, 1], [1, −1]]

so both motors turning the same way move the carriage along x, opposite ways along y. Power
balance τ·q̇ = F·ṗ gives τ = Jᵀ F and F = J⁻ᵀ τ. The finger frame (⊥, ∥) is the carriage frame
with the axis assignment and signs from config. Every map here is linear, so the same functions
serve positions, velocities and increments. Per drive, ``motor_sign`` turns both its angle and its
torque into the model's direction, ``torque_sign`` its torque alone (a motor wired with reversed
polarity, docs/conventions.md).
"""

from __future__ import annotations

from .config.schema import DrivesConfig, KinematicsConfig


class HManKinematics:
    """Motor angles ↔ finger-frame positions and motor torques ↔ finger-frame forces."""

    __slots__ = ("_n_idx", "_n_sign", "_t_idx", "_t_sign", "half_r", "r", "signs", "torque_signs")

    def __init__(self, kin: KinematicsConfig, drives: DrivesConfig | None = None) -> None:
        self.r = kin.pulley_radius_m
        self.half_r = 0.5 * self.r
        self._n_idx, self._n_sign = (
            "xy".index(kin.normal_axis[1]),
            1.0 if kin.normal_axis[0] == "+" else -1.0,
        )
        self._t_idx, self._t_sign = (
            "xy".index(kin.tangential_axis[1]),
            1.0 if kin.tangential_axis[0] == "+" else -1.0,
        )
        # Per-motor sign between the drive's reported direction and the model's q.
        self.signs = tuple(float(n.motor_sign) for n in drives.nodes) if drives else (1.0, 1.0)
        # ... and between the drive's torque and the model's τ: a motor wired with reversed
        # polarity (torque_sign -1) turns against its encoder's count.
        self.torque_signs = (
            tuple(float(n.motor_sign * n.torque_sign) for n in drives.nodes) if drives else (1.0, 1.0)
        )

    # carriage (px, py) ↔ finger (⊥, ∥): the config puts ⊥ and ∥ on different carriage axes
    # (KinematicsConfig), so one is x and the other y. Each map below is one Python frame (a
    # branch on the axis, written out in both): at 1 kHz they run four times a cycle, and a
    # helper call each cost as much as the arithmetic. The operations and their order are those
    # of p = J q and its sign flips, so the floats are the same bits (−0.0 included).
    def forward(self, q1: float, q2: float) -> tuple[float, float]:
        """Motor angles (rad, as the drives report them) → finger position (x⊥, x∥) in m.
        Also maps motor velocities to finger velocities."""
        s1, s2 = self.signs
        q1, q2 = s1 * q1, s2 * q2
        h = self.half_r
        if self._n_idx == 0:  # ⊥ along x: px = h (q1 + q2), py = h (q1 − q2)
            return self._n_sign * (h * (q1 + q2)), self._t_sign * (h * (q1 - q2))
        return self._n_sign * (h * (q1 - q2)), self._t_sign * (h * (q1 + q2))

    def inverse(self, normal: float, tangential: float) -> tuple[float, float]:
        """Finger position (m) → motor angles (rad, drive direction)."""
        px, py = self._to_carriage(normal, tangential)
        q1, q2 = (px + py) / self.r, (px - py) / self.r
        return self.signs[0] * q1, self.signs[1] * q2

    def forces_to_torques(self, normal: float, tangential: float) -> tuple[float, float]:
        """Finger-frame force on the end effector (N) → motor torques (N·m, drive direction): τ = Jᵀ F."""
        if self._n_idx == 0:
            fx, fy = self._n_sign * normal, self._t_sign * tangential
        else:
            fx, fy = self._t_sign * tangential, self._n_sign * normal
        h = self.half_r
        s1, s2 = self.torque_signs
        return s1 * (h * (fx + fy)), s2 * (h * (fx - fy))

    def torques_to_forces(self, tau1: float, tau2: float) -> tuple[float, float]:
        """Motor torques (N·m, drive direction) → finger-frame force (N): F = J⁻ᵀ τ."""
        s1, s2 = self.torque_signs
        t1, t2 = s1 * tau1, s2 * tau2
        r = self.r
        if self._n_idx == 0:  # Fx = (τ1 + τ2) / r, Fy = (τ1 − τ2) / r
            return self._n_sign * ((t1 + t2) / r), self._t_sign * ((t1 - t2) / r)
        return self._n_sign * ((t1 - t2) / r), self._t_sign * ((t1 + t2) / r)

    def _to_carriage(self, normal: float, tangential: float) -> tuple[float, float]:
        if self._n_idx == 0:
            return self._n_sign * normal, self._t_sign * tangential
        return self._t_sign * tangential, self._n_sign * normal
