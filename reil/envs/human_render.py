"""`render_mode="human"` for the project's environments: a pygame window that shows the same
image `rgb_array` returns, paced at the environment's `render_fps` (Gymnasium's convention: in
human mode `reset` and `step` draw, and `render` returns None). Headless machines run it under
`SDL_VIDEODRIVER=dummy`. pygame is imported on first use, so an environment without a human
window never loads it.
"""
from __future__ import annotations

import numpy as np


class HumanWindow:
    def __init__(self, title: str, fps: float):
        self.title, self.fps = title, fps
        self._screen = None
        self._clock = None

    def show(self, image: np.ndarray) -> None:
        import pygame

        img = np.ascontiguousarray(np.asarray(image, np.uint8)[..., :3])
        h, w = img.shape[:2]
        # another window of this process (one display at a time in pygame) may have replaced ours
        if self._screen is None or pygame.display.get_surface() is not self._screen or self._screen.get_size() != (w, h):
            pygame.display.init()
            self._screen = pygame.display.set_mode((w, h))
            pygame.display.set_caption(self.title)
            self._clock = pygame.time.Clock()
        pygame.event.pump()  # a window whose events are never read is marked "not responding"
        pygame.surfarray.blit_array(self._screen, img.swapaxes(0, 1))
        pygame.display.flip()
        self._clock.tick(self.fps)

    def close(self) -> None:
        if self._screen is not None:
            import pygame

            if pygame.display.get_init() and pygame.display.get_surface() is self._screen:
                pygame.display.quit()
            self._screen = None
