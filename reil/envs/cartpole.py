"""Continuous cart-pole (SPEC 3): the authors' modification of CartPole-v1.

The physics is written once, as `cartpole_step`, a pure function of `(state, action)` that works
on NumPy and on JAX arrays (broadcasting over any leading batch dimensions): the Gymnasium
environment below and the vectorised benchmark both call it. Differences from Gymnasium's
discrete CartPole-v1: force 30 N * a with a in [-1, 1] (not +-10 N) and failure at 15 degrees
(not 12); episode limit 3000 steps.
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

GRAVITY = 9.8
MASS_CART = 1.0
MASS_POLE = 0.1
HALF_LENGTH = 0.5
FORCE_MAG = 30.0
DT = 0.02
X_FAIL = 2.4
THETA_FAIL = 15.0 * math.pi / 180.0
MAX_EPISODE_STEPS = 3000
RESET_BOUND = 0.05
R_TASK = 1.0  # reward per step; also min(R_task) for the r_int constraint

TOTAL_MASS = MASS_CART + MASS_POLE
POLE_MASS_LENGTH = MASS_POLE * HALF_LENGTH


def _xp(a):
    """NumPy for NumPy inputs, jax.numpy otherwise (imported lazily: the env needs no JAX)."""
    if isinstance(a, (np.ndarray, np.generic, float, int)):
        return np
    import jax.numpy as jnp

    return jnp


def cartpole_step(state, action):
    """One Euler step of the classic cart-pole. `state[..., :] = (x, x_dot, theta, theta_dot)`,
    `action[..., 0]` in [-1, 1] (clipped here). Returns the next state, same array type."""
    xp = _xp(state)
    x, x_dot, theta, theta_dot = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    force = FORCE_MAG * xp.clip(action[..., 0], -1.0, 1.0)
    cos, sin = xp.cos(theta), xp.sin(theta)
    temp = (force + POLE_MASS_LENGTH * theta_dot**2 * sin) / TOTAL_MASS
    theta_acc = (GRAVITY * sin - cos * temp) / (HALF_LENGTH * (4.0 / 3.0 - MASS_POLE * cos**2 / TOTAL_MASS))
    x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos / TOTAL_MASS
    # Gymnasium's "euler" integrator: positions move with the old velocities.
    return xp.stack([x + DT * x_dot, x_dot + DT * x_acc, theta + DT * theta_dot, theta_dot + DT * theta_acc], axis=-1)


def cartpole_failed(state):
    """Task failure (a true terminal state): cart off the track or pole past 15 degrees."""
    xp = _xp(state)
    return (xp.abs(state[..., 0]) > X_FAIL) | (xp.abs(state[..., 2]) > THETA_FAIL)


class ContinuousCartPoleEnv(gym.Env):
    """`reil/ContinuousCartPole-v0`: obs (x, x_dot, theta, theta_dot), action a in [-1, 1].

    Reward 1 per step (also on the failing step); `terminated` on failure; the 3000-step limit
    is Gymnasium's TimeLimit (registered `max_episode_steps`), so it shows as `truncated`.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": int(1 / DT)}

    def __init__(self, render_mode: str | None = None):
        high = np.array([X_FAIL * 2, np.finfo(np.float32).max, THETA_FAIL * 2, np.finfo(np.float32).max], np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.state: np.ndarray | None = None
        self._human = None  # the pygame window of render_mode="human", opened on first draw

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Uniform reset in [-0.05, 0.05]^4; `options={"low": ..., "high": ...}` (scalars or
        4-vectors) widens it, as Gymnasium's classic-control CartPole allows."""
        super().reset(seed=seed)
        low, high = -RESET_BOUND, RESET_BOUND
        if options:
            low, high = np.asarray(options.get("low", low), np.float64), np.asarray(options.get("high", high), np.float64)
            if np.any(low > high):
                raise ValueError(f"reset options need low <= high, got low={low}, high={high}")
        self.state = self.np_random.uniform(low, high, size=(4,)).astype(np.float32)
        if self.render_mode == "human":
            self.render()
        return self.state.copy(), {}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float32).reshape(1)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {action!r}")
        self.state = cartpole_step(self.state, a).astype(np.float32)
        terminated = bool(cartpole_failed(self.state))
        if self.render_mode == "human":
            self.render()
        return self.state.copy(), R_TASK, terminated, False, {}

    def render(self):
        """`rgb_array`: the scene as an RGB image (400x240); `human`: the same image in a pygame
        window at 50 frames per second (returns None)."""
        if self.render_mode is None:
            return None
        img = draw_cartpole(self.state if self.state is not None else np.zeros(4, np.float32))
        if self.render_mode == "rgb_array":
            return img
        if self._human is None:
            from reil.envs.human_render import HumanWindow

            self._human = HumanWindow("reil ContinuousCartPole", self.metadata["render_fps"])
        self._human.show(img)
        return None

    def close(self):
        if self._human is not None:
            self._human.close()
            self._human = None


CART_SIZE_M = (0.58, 0.29)  # drawn cart (width, height); only the pole's length is physical
POLE_WIDTH_M = 0.1


def draw_cartpole(state, width: int = 400, height: int = 240) -> np.ndarray:
    """The cart-pole at `state` as an RGB image (H, W, 3) uint8 (rgb_array and human rendering):
    `draw_cartpole_surface` as an array."""
    import pygame

    return np.ascontiguousarray(pygame.surfarray.array3d(draw_cartpole_surface(state, width, height)).swapaxes(0, 1))


def draw_cartpole_surface(state, width: int = 400, height: int = 240):
    """The cart-pole at `state` on an off-screen pygame surface (no display needed; the teleop
    window blits it as it is). The track spans +-1.2 x the failure bound, and the cart and the
    pole are polygons (filled, then an anti-aliased outline), so a pole at any angle is one
    solid shape."""
    import pygame
    from pygame import gfxdraw

    surf = pygame.Surface((width, height))
    surf.fill((255, 255, 255))
    scale = width / (2 * X_FAIL * 1.2)
    ground = round(height * 0.7)
    pygame.draw.line(surf, (80, 80, 80), (0, ground), (width, ground), max(1, round(height / 120)))
    for sign in (-1, 1):  # the failure bounds of the cart's position
        bx = round(width / 2 + sign * X_FAIL * scale)
        pygame.draw.line(surf, (200, 80, 80), (bx, ground - round(0.15 * scale)), (bx, ground), 2)
    cx = width / 2 + float(state[0]) * scale
    cw, ch = CART_SIZE_M[0] * scale, CART_SIZE_M[1] * scale
    cart = [(cx - cw / 2, ground - ch), (cx + cw / 2, ground - ch), (cx + cw / 2, ground), (cx - cw / 2, ground)]
    _aa_polygon(surf, gfxdraw, cart, (40, 40, 40))
    theta = float(state[2])
    pivot = np.array([cx, ground - ch])
    along = np.array([np.sin(theta), -np.cos(theta)]) * (2 * HALF_LENGTH * scale)
    across = np.array([np.cos(theta), np.sin(theta)]) * (POLE_WIDTH_M * scale / 2)
    pole = [pivot - across, pivot + along - across, pivot + along + across, pivot + across]
    _aa_polygon(surf, gfxdraw, pole, (200, 120, 60))
    r = max(2, round(POLE_WIDTH_M * scale / 2))
    gfxdraw.filled_circle(surf, round(pivot[0]), round(pivot[1]), r, (120, 120, 160))
    gfxdraw.aacircle(surf, round(pivot[0]), round(pivot[1]), r, (120, 120, 160))
    return surf


def _aa_polygon(surf, gfxdraw, points, color) -> None:
    pts = [(round(float(x)), round(float(y))) for x, y in points]
    gfxdraw.filled_polygon(surf, pts, color)
    gfxdraw.aapolygon(surf, pts, color)
