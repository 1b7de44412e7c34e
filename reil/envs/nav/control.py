"""The robot's 100 Hz low-level controller (SPEC 4), kept free of MuJoCo so that the same code
can drive a real robot's motor driver and be unit-tested on its own.

The agent's 2 Hz command `(v, omega)` becomes two wheel-speed references (differential-drive
kinematics). An outer P loop on the wheel-speed *difference* shifts the references in opposite
directions, so that a yaw-rate error is corrected even while both wheels track their own
reference on average (one wheel slipping or loaded more than the other). An independent PI loop
per wheel then turns each wheel's speed error into a motor command (torque in the simulator).

Everything is a pure function of `(params, state, inputs) -> (state, outputs)` on Python floats:
it runs 50 times per agent step inside the simulator loop, where numpy's per-call overhead on
two-element arrays would cost more than the physics.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True)
class DriveParams:
    """Geometry and gains of the wheel controller. Geometry and limits come from the robot
    (`reil.envs.nav.model` for the simulated one); the default gains were tuned on it: about
    0.1 s rise time, steady state exact, 10-20 % overshoot on full-scale reversals where the
    motors saturate."""

    wheel_radius: float
    """m."""
    track: float
    """Distance between the two wheel contact points, m."""
    dt: float
    """Control period, s (100 Hz)."""
    u_max: float
    """Motor command limit (torque, N m); the integrator is clamped so that it alone cannot
    exceed it (anti-windup)."""
    kp: float = 0.03
    """Wheel PI proportional gain, N m per rad/s."""
    ki: float = 0.2
    """Wheel PI integral gain, N m per rad."""
    k_diff: float = 1.0
    """Outer P gain on the wheel-speed difference (dimensionless: rad/s of reference shift per
    rad/s of difference error)."""


class DriveState(NamedTuple):
    """Integrator states of the two wheel PI loops (N m contributions)."""

    int_left: float = 0.0
    int_right: float = 0.0


def body_to_wheels(v: float, omega: float, p: DriveParams) -> tuple[float, float]:
    """Wheel angular velocity references (left, right) in rad/s for body velocities
    `v` (m/s, forward) and `omega` (rad/s, counter-clockwise)."""
    half = 0.5 * omega * p.track
    return (v - half) / p.wheel_radius, (v + half) / p.wheel_radius


def wheels_to_body(w_left: float, w_right: float, p: DriveParams) -> tuple[float, float]:
    """Inverse of `body_to_wheels`: body (v, omega) from wheel speeds (odometry)."""
    r = p.wheel_radius
    return 0.5 * r * (w_left + w_right), r * (w_right - w_left) / p.track


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


def drive_step(p: DriveParams, s: DriveState, v: float, omega: float,
               w_left: float, w_right: float) -> tuple[DriveState, float, float]:
    """One 100 Hz tick: command `(v, omega)`, measured wheel speeds -> (state, u_left, u_right)."""
    ref_l, ref_r = body_to_wheels(v, omega, p)
    # outer loop: positive when the right wheel is slower than it should be relative to the left
    diff_err = (ref_r - ref_l) - (w_right - w_left)
    shift = 0.5 * p.k_diff * diff_err
    e_l = ref_l - shift - w_left
    e_r = ref_r + shift - w_right
    i_l = _clip(s.int_left + p.ki * p.dt * e_l, p.u_max)
    i_r = _clip(s.int_right + p.ki * p.dt * e_r, p.u_max)
    u_l = _clip(p.kp * e_l + i_l, p.u_max)
    u_r = _clip(p.kp * e_r + i_r, p.u_max)
    return DriveState(i_l, i_r), u_l, u_r
