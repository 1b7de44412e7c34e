"""A small NumPy rasteriser for the cart-pole (rgb_array rendering without a display)."""
from __future__ import annotations

import numpy as np

from reil.envs.cartpole import HALF_LENGTH, X_FAIL


def draw_cartpole(state, width: int = 400, height: int = 240) -> np.ndarray:
    img = np.full((height, width, 3), 255, np.uint8)
    scale = width / (2 * X_FAIL * 1.2)
    ground = int(height * 0.7)
    img[ground:ground + 2, :] = 80
    cx = int(width / 2 + float(state[0]) * scale)
    cw, ch = 40, 20
    img[max(ground - ch, 0):ground, max(cx - cw // 2, 0):max(min(cx + cw // 2, width), 0)] = (40, 40, 40)
    theta = float(state[2])
    pole_len = 2 * HALF_LENGTH * scale
    for s in np.linspace(0.0, 1.0, int(pole_len)):
        px = int(cx + s * pole_len * np.sin(theta))
        py = int(ground - ch - s * pole_len * np.cos(theta))
        if 0 <= py < height:
            img[py, max(px - 3, 0):min(px + 3, width)] = (200, 120, 60)
    return img
