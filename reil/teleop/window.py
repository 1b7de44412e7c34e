"""The teleop window: the scene, a HUD, and real-time pacing of the environment.

`PacedEnv` wraps the environment so that the one interaction loop
(`reil.interaction.loop.run_episode`) runs unchanged: each `step` returns only at the next
control tick (50 Hz CartPole, 2 Hz navigation, times `speed`), and while it waits the window
keeps drawing and reading events. Waiting *after* the step means the supervisor's
`wants_control` is asked right at the tick, with the input the person gave while watching
the new state (no extra period of latency).
"""
from __future__ import annotations

import collections
import threading
import time
from typing import Callable

import gymnasium as gym
import numpy as np

from reil.supervisors.human import HumanSupervisor

SceneFn = Callable[[object, object], np.ndarray]  # (obs, env) -> RGB uint8 (H, W, 3)
HUD_WIDTH = 280


class TeleopQuit(Exception):
    """The person closed the window or pressed Esc."""


class TeleopWindow:
    def __init__(self, human: HumanSupervisor, scene: SceneFn, scene_size: tuple[int, int], *,
                 title: str = "reil teleop", max_fps: float = 60.0):
        import pygame

        self._pg = pygame
        pygame.init()
        self.human = human
        self.scene = scene
        w, h = scene_size
        self.size = (w + HUD_WIDTH, max(h, 360))
        self.screen = pygame.display.set_mode(self.size)
        pygame.display.set_caption(title)
        self.font = pygame.font.Font(None, 22)
        self.big = pygame.font.Font(None, 34)
        self.min_frame_s = 1.0 / max_fps
        self.paused = False
        self.quit = False
        self.busy = False  # inside `run_while`
        self.hud: dict = {"episode": 0, "supervised": 0, "supervised_total": 0, "steps": 0, "rates": [],
                          "learner": ""}
        self.frame_times: collections.deque = collections.deque(maxlen=600)
        self.frame_count = 0  # frames drawn since the window opened
        self._scene_surf = None
        self._last_frame = 0.0

    # ----------------------------------------------------------------- scene and events
    def show(self, obs, env) -> None:
        img = np.ascontiguousarray(self.scene(obs, env)[..., :3])
        self._scene_surf = self._pg.surfarray.make_surface(img.swapaxes(0, 1))

    def pump(self) -> None:
        pg = self._pg
        for event in pg.event.get():
            if event.type == pg.QUIT:
                self.quit = True
            self.human.handle_event(event)
        if self.human.take_pause_request():
            self.paused = not self.paused
        if self.human.take_quit_request():
            self.quit = True
        if self.quit:
            raise TeleopQuit()

    def wait_until(self, deadline: float) -> None:
        """Draw and read events until `deadline` (perf_counter) has passed and nothing is paused."""
        while True:
            self.pump()
            now = time.perf_counter()
            if now - self._last_frame >= self.min_frame_s:
                self.frame()
                now = time.perf_counter()
            if now >= deadline and not self.paused:
                return
            wake = self._last_frame + self.min_frame_s
            if not self.paused:
                wake = min(wake, deadline)
            time.sleep(max(wake - now, 0.0005))

    def run_while(self, work: Callable[[], object], status: str = "training...") -> object:
        """`work()` in a thread while the window keeps drawing and reading events (the
        between-episode training: XLA releases the GIL while it computes). Esc / closing the
        window during the work is remembered, not raised: the work (storing the episode) always
        completes, and the next `pump` raises `TeleopQuit`. Re-raises what `work` raised."""
        out: dict = {}

        def target() -> None:
            try:
                out["value"] = work()
            except BaseException as e:  # noqa: BLE001 - re-raised in the window thread
                out["error"] = e

        thread = threading.Thread(target=target, name="reil-between-episodes", daemon=True)
        self.hud["learner"], self.busy = status, True
        t0 = time.perf_counter()
        thread.start()
        try:
            while thread.is_alive():
                try:
                    self.pump()
                except TeleopQuit:
                    pass
                if time.perf_counter() - self._last_frame >= self.min_frame_s:
                    self.hud["learner"] = f"{status} {time.perf_counter() - t0:.0f} s"
                    self.frame()
                thread.join(max(self._last_frame + self.min_frame_s - time.perf_counter(), 0.0005))
        finally:
            self.busy = False
        if "error" in out:
            raise out["error"]
        return out.get("value")

    def idle(self, seconds: float) -> None:
        self.wait_until(time.perf_counter() + seconds)

    def fps(self, over_s: float = 1.0) -> float:
        """Frames per second over the last `over_s` seconds."""
        now = time.perf_counter()
        n = sum(1 for t in self.frame_times if now - t <= over_s)
        return n / over_s

    # ----------------------------------------------------------------- drawing
    def frame(self) -> None:
        pg = self._pg
        self.screen.fill((24, 24, 28))
        if self._scene_surf is not None:
            self.screen.blit(self._scene_surf, (0, 0))
        self._draw_hud()
        pg.display.flip()
        self._last_frame = time.perf_counter()
        self.frame_times.append(self._last_frame)
        self.frame_count += 1

    def _text(self, s: str, x: int, y: int, color=(220, 220, 220), font=None) -> int:
        surf = (font or self.font).render(s, True, color)
        self.screen.blit(surf, (x, y))
        return y + surf.get_height() + 4

    def _draw_hud(self) -> None:
        pg, h = self._pg, self.hud
        x = self.size[0] - HUD_WIDTH + 12
        driving = self.human._driver() is not None
        y = self._text("YOU DRIVE" if driving else "agent drives", x, 12,
                       (255, 170, 60) if driving else (120, 200, 255), self.big)
        y = self._text(f"episode {h['episode']}   step {h['steps']}", x, y + 6)
        y = self._text(f"supervised this episode: {h['supervised']}", x, y)
        y = self._text(f"supervised in total: {h['supervised_total']}", x, y)
        rates = h["rates"][-40:]
        if rates:
            y = self._text(f"intervention rate: last {rates[-1]:.0%}, mean(5) {np.mean(rates[-5:]):.0%}", x, y)
            bw, bh = HUD_WIDTH - 24, 60
            pg.draw.rect(self.screen, (60, 60, 70), (x, y, bw, bh), 1)
            pts = [(x + int(i * (bw - 1) / max(len(rates) - 1, 1)), y + bh - 1 - int(r * (bh - 2))) for i, r in enumerate(rates)]
            if len(pts) > 1:
                pg.draw.lines(self.screen, (255, 170, 60), False, pts, 2)
            y += bh + 6
        if h.get("learner"):
            y = self._text(h["learner"], x, y, (170, 220, 170))
        y = self._text(f"{self.fps():.0f} fps", x, y, (140, 140, 140))
        if self.paused:
            self._text("PAUSED (P)", x, y + 8, (255, 90, 90), self.big)
        keys = ["Space hold: take over", "arrows: steer", "Enter: task done (f_s)", "P: pause   Esc: quit"]
        yy = self.size[1] - 4 - len(keys) * 20
        for k in keys:
            yy = self._text(k, x, yy, (140, 140, 140)) - 4

    def close(self) -> None:
        self._pg.display.quit()


class PacedEnv(gym.Wrapper):
    """Real-time pacing through the window; the person's task-end signal ends the episode
    (as a truncation: it is the person's cut, not an environment terminal)."""

    def __init__(self, env, window: TeleopWindow, hz: float, speed: float = 1.0, start_delay_s: float = 0.0):
        super().__init__(env)
        if hz <= 0 or speed <= 0:
            raise ValueError(f"control rate and --speed must be > 0, got {hz} Hz x {speed}")
        self.window = window
        self.period = 1.0 / (hz * speed)
        self.start_delay_s = start_delay_s
        self._next = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.window.show(obs, self.env)
        self.window.wait_until(time.perf_counter() + self.start_delay_s)
        self._next = time.perf_counter()
        return obs, info

    def step(self, action):
        obs, r, terminated, truncated, info = self.env.step(action)
        self.window.show(obs, self.env)
        self._next += self.period
        now = time.perf_counter()
        if self._next < now - self.period:  # fell behind (slow updates): do not rush to catch up
            self._next = now
        self.window.wait_until(self._next)
        if self.window.human.task_done_pending:
            truncated = True
        return obs, r, terminated, truncated, info


# --------------------------------------------------------------------------- scenes
CARTPOLE_SCENE = (600, 360)
NAV_SCENE = (640, 320)


def cartpole_scene(obs, env) -> np.ndarray:
    from reil.envs.cartpole import draw_cartpole

    return draw_cartpole(np.asarray(obs), *CARTPOLE_SCENE)


def nav_scene(obs, env) -> np.ndarray:
    """The camera frame enlarged (nearest neighbour, what the agent sees) beside the top-down map."""
    w, h = NAV_SCENE
    half = w // 2
    cam = np.asarray(obs, np.uint8)
    k = max(1, min(half // cam.shape[1], h // cam.shape[0]))
    big = cam.repeat(k, axis=0).repeat(k, axis=1)
    out = np.full((h, w, 3), 30, np.uint8)
    out[:big.shape[0], :big.shape[1]] = big[:h, :half]
    top = np.asarray(env.unwrapped.top_down_map(half), np.uint8)[:h, :half, :3]
    out[:top.shape[0], half:half + top.shape[1]] = top
    return out
