"""The teleop window: the scene, a HUD, real-time pacing of the environment, and saving what
the window shows (a video of the session, screenshots).

`PacedEnv` wraps the environment so that the one interaction loop
(`reil.interaction.loop.run_episode`) runs unchanged: each `step` returns only at the next
control tick (50 Hz CartPole, 2 Hz navigation, times `speed`), and while it waits the window
keeps drawing and reading events. Waiting *after* the step means the supervisor's
`wants_control` is asked right at the tick, with the input the person gave while watching
the new state (no extra period of latency).

The HUD is laid out by measured width (`font.size`): every line is wrapped, or a word too long
for the panel abbreviated, so that nothing runs past the panel at any window size; what does
not fit below is left out rather than drawn over (`TeleopWindow.text_rects` lists what was
drawn, for tests).

The critic's take-over prediction (`takeover`, read every frame: `Session.prediction`) is a
risk gauge along the foot of the scene, and while the agent drives and a take-over is predicted
within `ask_within` steps, a "TAKE OVER?" banner over the scene (with `ask_sound`, a short beep
when it appears). It only asks: the person still decides, with Space, as always.
"""
from __future__ import annotations

import collections
import math
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

from reil.supervisors.human import HumanSupervisor

SceneFn = Callable[[object, object, tuple[int, int]], object]  # (obs, env, (w, h)) -> RGB uint8 (H, W, 3) or a pygame Surface
DEFAULT_SIZE = (900, 400)  # the whole window (scene + HUD), pixels
SMALL_SIZE = (640, 300)
SCREENSHOT_KEY = "S"
GIF_MAX_FPS = 25.0  # browsers play GIF frame delays under 20 ms slowly (as 100 ms); 40 ms is safe
GIF_MAX_FRAMES = 1500  # a GIF is encoded at the end, from memory: a minute at 25 frames per second

BG, PANEL_BG, TEXT, DIM = (24, 24, 28), (34, 34, 40), (225, 225, 225), (150, 150, 155)
PERSON, AGENT, WARN, REC = (255, 150, 40), (90, 170, 255), (255, 90, 90), (235, 60, 60)
ASK, SAFE = (235, 90, 220), (130, 220, 130)  # the take-over prompt (unlike any driver's colour); none predicted
DEFAULT_ASK_WITHIN = 10  # steps: the prompt's horizon where the run's config sets none (`ask_within`)
PHASE_COLORS = {"compiling": (255, 210, 90), "training": (130, 220, 130), "waiting": (170, 190, 230),
                "idle": DIM, "behind": (255, 170, 90), "off": DIM}


class TeleopQuit(Exception):
    """The person closed the window or pressed Esc."""


def fit_text(font, text: str, width: int) -> list[str]:
    """`text` wrapped at spaces into lines no wider than `width` pixels (measured with
    `font.size`); a word wider than a whole line is cut and ends in an ellipsis."""
    lines: list[str] = []
    cur = ""
    for word in text.split():
        cand = f"{cur} {word}" if cur else word
        if font.size(cand)[0] <= width:
            cur = cand
            continue
        if cur:
            lines.append(cur)
        cur = word if font.size(word)[0] <= width else _abbreviate(font, word, width)
    if cur:
        lines.append(cur)
    return lines or [""]


def _abbreviate(font, word: str, width: int) -> str:
    while word and font.size(word + "…")[0] > width:
        word = word[:-1]
    return word + "…" if word else ""


def takeover_text(k: float | None, note: str = "no critic") -> str:
    """The gauge's words for a prediction of `k` agent steps to the next take-over."""
    if k is None:
        return f"take-over prediction: {note}"
    if math.isinf(k):
        return "no take-over predicted"
    if k < 0.5:
        return "take-over now"
    n = round(k)
    return f"take-over in ~{n} step{'' if n == 1 else 's'}"


def takeover_risk(k: float | None, within: int) -> float:
    """The gauge's fill in [0, 1]: `within / (within + k)`, so a take-over predicted within
    `within` steps fills it past half; 0 where none is predicted."""
    if k is None or math.isinf(k):
        return 0.0
    return within / (within + max(k, 0.0))


class Beep:
    """A short tone through `pygame.mixer` (`--ask-sound`). Without an audio device (the mixer
    does not start) it plays nothing, says so once on stderr, and never raises."""

    def __init__(self, pygame):
        self._pg, self._sound, self.failed, self.played = pygame, None, False, 0

    def play(self) -> None:
        if self.failed:
            return
        try:
            if self._sound is None:
                self._sound = self._make()
            self._sound.play()
            self.played += 1
        except Exception as e:  # noqa: BLE001 - any audio failure only silences the cue
            self.failed = True
            print(f"reil teleop: no sound for the take-over prompt ({type(e).__name__}: {e})", file=sys.stderr)

    def _make(self):
        mixer = self._pg.mixer
        if mixer.get_init() is None or mixer.get_init()[1] != -16:  # the tone below is signed 16-bit
            mixer.quit()
            mixer.init(frequency=44100, size=-16, channels=1)
        rate, _, channels = mixer.get_init()
        t = np.arange(int(rate * 0.12)) / rate
        tone = np.sin(2 * np.pi * 880.0 * t) * np.minimum(1.0, np.minimum(t, t[-1] - t) / 0.01)  # no clicks
        wave = (0.3 * 32767 * tone).astype(np.int16)
        if channels > 1:
            wave = np.repeat(wave[:, None], channels, axis=1)
        return mixer.Sound(buffer=np.ascontiguousarray(wave).tobytes())


def hud_width(window_width: int) -> int:
    """The HUD panel's width: a third of the window, at least 200 px."""
    return max(200, window_width // 3)


class VideoRecorder:
    """What the window shows, one video frame per drawn window frame, played at `fps` (the
    window's frame rate): MP4 (or any ffmpeg format) through imageio's ffmpeg plugin, streamed
    to disk; GIF through imageio's pillow plugin, encoded when the recording closes, so it is
    for short clips (at most `GIF_MAX_FRAMES` frames), keeping every k-th window frame so that
    it plays at `GIF_MAX_FPS` or less. Where the machine draws fewer frames than `fps`, the
    video plays faster than the session ran."""

    def __init__(self, path, fps: float):
        import imageio.v2 as imageio

        self.path = Path(path)
        self.gif = self.path.suffix.lower() == ".gif"
        self.every = max(1, int(np.ceil(fps / GIF_MAX_FPS))) if self.gif else 1
        self.fps = fps / self.every
        self.frames = 0  # written (or, for a GIF, kept)
        self.full = False
        self._seen = 0
        self._gif_frames: list[np.ndarray] = []
        self._writer = None
        if not self.gif:
            self._writer = imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7,
                                              macro_block_size=1, pixelformat="yuv420p")

    def add(self, frame: np.ndarray) -> None:
        self._seen += 1
        if (self._seen - 1) % self.every or self.full:
            return
        if self.gif:
            if len(self._gif_frames) >= GIF_MAX_FRAMES:
                self.full = True
                return
            self._gif_frames.append(frame)
        else:
            h, w = frame.shape[:2]  # yuv420p needs even sides
            frame = np.ascontiguousarray(frame[:h - h % 2, :w - w % 2])
            if self.frames:
                self._writer.append_data(frame)
            else:
                import warnings

                with warnings.catch_warnings():
                    # the first frame starts ffmpeg: the forked child execs at once and runs no JAX
                    warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
                    self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        elif self.gif and self._gif_frames:
            import imageio.v3 as iio

            iio.imwrite(self.path, np.stack(self._gif_frames), plugin="pillow",
                        duration=round(1000.0 / self.fps), loop=0, optimize=True)
            self._gif_frames = []


class TeleopWindow:
    def __init__(self, human: HumanSupervisor, scene: SceneFn, size: tuple[int, int] = DEFAULT_SIZE, *,
                 title: str = "reil teleop", max_fps: float = 60.0, record_video=None, screenshot_dir=".",
                 ask_within: int = DEFAULT_ASK_WITHIN, ask_sound: bool = False):
        import pygame

        self._pg = pygame
        pygame.init()
        self.human = human
        self.scene = scene
        self.size = (int(size[0]), int(size[1]))
        self.hud_w = hud_width(self.size[0])
        self.scene_size = (self.size[0] - self.hud_w, self.size[1])
        self.panel = pygame.Rect(self.scene_size[0], 0, self.hud_w, self.size[1])
        self.screen = pygame.display.set_mode(self.size)
        pygame.display.set_caption(title)
        fs = max(14, min(22, self.size[1] // 18))
        self.font = pygame.font.Font(None, fs)
        self.small = pygame.font.Font(None, max(13, fs - 3))
        self.big = pygame.font.Font(None, int(fs * 1.5))
        self.max_fps = max_fps
        self.min_frame_s = 1.0 / max_fps
        self.paused = False
        self.quit = False
        self.busy = False  # inside `run_while`
        self.hud: dict = {"episode": 0, "supervised": 0, "supervised_total": 0, "steps": 0, "rates": [],
                          "learner": "", "hz": None}
        self.learner_status: Callable[[], str] | None = None
        """Called every frame for the learner line (what the learner is doing right now)."""
        if ask_within < 1:
            raise ValueError(f"ask_within must be >= 1, got {ask_within}")
        self.takeover: Callable[[], float | None] | None = None
        """Called every frame: steps to the next take-over predicted at the agent's latest
        observation (`inf`: none; None: none yet). None: nothing predicts (`takeover_off` says why)."""
        self.takeover_off = "no critic"
        self.ask_within = int(ask_within)
        self.asking = False  # the "take over?" prompt is on (the last frame drew it)
        self.asks = 0  # times it came on
        self.beep = Beep(pygame) if ask_sound else None
        self.preparing: dict | None = None  # the "preparing the learner" screen's state
        self.frame_times: collections.deque = collections.deque(maxlen=600)
        self.frame_count = 0  # frames drawn since the window opened
        self.text_rects: list = []
        """(rect, text, bounds) of every text drawn in the last frame: where its rendered surface
        went, and the rectangle (HUD panel, scene, window) it must stay inside."""
        self._bounds = pygame.Rect(0, 0, *self.size)
        self.recorder = VideoRecorder(record_video, max_fps) if record_video else None
        self.screenshot_dir = Path(screenshot_dir)
        self.screenshots: list[Path] = []
        self._notice: tuple[str, float] | None = None  # (text, until perf_counter)
        self._scene_surf = None
        self._cache: dict = {}
        self._last_frame = 0.0

    # ----------------------------------------------------------------- scene and events
    def show(self, obs, env) -> None:
        img = self.scene(obs, env, self.scene_size)
        if isinstance(img, self._pg.Surface):
            surf = img
        else:
            surf = self._pg.surfarray.make_surface(np.ascontiguousarray(np.asarray(img)[..., :3]).swapaxes(0, 1))
        if surf.get_size() != self.scene_size:  # keep the aspect ratio, centred
            sw, sh = surf.get_size()
            k = min(self.scene_size[0] / sw, self.scene_size[1] / sh)
            surf = self._pg.transform.smoothscale(surf, (max(1, round(sw * k)), max(1, round(sh * k))))
        self._scene_surf = surf

    def pump(self) -> None:
        pg = self._pg
        for event in pg.event.get():
            if event.type == pg.QUIT:
                self.quit = True
            elif event.type == pg.KEYDOWN and event.key == pg.K_s:
                self.screenshot()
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
                    self.hud["learner"] = f"{status.rstrip('.')} ({time.perf_counter() - t0:.0f} s)"
                    self.frame()
                thread.join(max(self._last_frame + self.min_frame_s - time.perf_counter(), 0.0005))
        finally:
            self.busy = False
        if "error" in out:
            raise out["error"]
        return out.get("value")

    def prepare(self, stages: Sequence[tuple[str, Callable[[], object]]], title: str = "preparing the learner") -> list[float]:
        """Run `stages` ((label, work) pairs, in order, in a thread) behind a full-window screen:
        the title, each stage with its time (the running one with its seconds so far) and a
        moving bar. A stage that returns a list of stages appends them. Returns each stage's
        seconds. Esc is remembered as in `run_while`."""
        stages, times = list(stages), []
        self.preparing = {"title": title, "labels": [s[0] for s in stages], "times": times, "t0": time.perf_counter()}

        def work() -> None:
            i = 0
            while i < len(stages):
                t = time.perf_counter()
                more = stages[i][1]()
                times.append(time.perf_counter() - t)
                if isinstance(more, list):
                    stages.extend(more)
                    self.preparing["labels"] = [s[0] for s in stages]
                self.preparing["t0"] = time.perf_counter()
                i += 1

        try:
            self.run_while(work, title)
        finally:
            self.preparing = None
        return times

    def idle(self, seconds: float) -> None:
        self.wait_until(time.perf_counter() + seconds)

    def fps(self, over_s: float = 1.0) -> float:
        """Frames per second over the last `over_s` seconds."""
        now = time.perf_counter()
        n = sum(1 for t in self.frame_times if now - t <= over_s)
        return n / over_s

    # ----------------------------------------------------------------- saving what it shows
    def grab(self) -> np.ndarray:
        """The window's current image, RGB uint8 (H, W, 3)."""
        return np.ascontiguousarray(self._pg.surfarray.array3d(self.screen).swapaxes(0, 1))

    def screenshot(self) -> Path:
        """The window as a PNG in `screenshot_dir` (the `S` key)."""
        import imageio.v3 as iio

        self.screenshot_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        path = self.screenshot_dir / f"reil-screenshot-{stamp}-{len(self.screenshots):03d}.png"
        iio.imwrite(path, self.grab())
        self.screenshots.append(path)
        self._notice = (f"screenshot saved: {path}", time.perf_counter() + 3.0)
        return path

    # ----------------------------------------------------------------- drawing
    def frame(self) -> None:
        pg = self._pg
        self.screen.fill(BG)
        self.text_rects = []
        if self.preparing is not None:
            self._bounds = pg.Rect(0, 0, *self.size)
            self._draw_preparing()
        else:
            if self._scene_surf is not None:
                sw, sh = self._scene_surf.get_size()
                self.screen.blit(self._scene_surf, ((self.scene_size[0] - sw) // 2, (self.scene_size[1] - sh) // 2))
            if self._driving():  # the take-over, unmistakable: a frame round the scene too
                pg.draw.rect(self.screen, PERSON, (0, 0, *self.scene_size), 5)
            self._ask()
            self._gauge()
            if self.paused:
                self._bounds = pg.Rect(0, 0, *self.scene_size)
                self._banner("PAUSED (P to resume)", WARN, 0, self.scene_size[0], self.scene_size[1] // 2 - 20)
            self._bounds = self.panel
            self._draw_hud()
        pg.display.flip()
        if self.recorder is not None and self.preparing is None and self._scene_surf is not None:
            self.recorder.add(self.grab())  # from the first episode's first scene on
        self._last_frame = time.perf_counter()
        self.frame_times.append(self._last_frame)
        self.frame_count += 1

    def _driving(self) -> bool:
        return self.human._driver() is not None

    def _prediction(self) -> float | None:
        return None if self.takeover is None or self.busy else self.takeover()

    def _ask(self) -> None:
        """The prompt: a banner over the scene (and a frame round it) while the agent drives and
        a take-over is predicted within `ask_within` steps; the beep when it comes on."""
        k = self._prediction()
        was, self.asking = self.asking, (k is not None and k <= self.ask_within and not self._driving()
                                         and not self.paused and self._scene_surf is not None)
        if not self.asking:
            return
        pg = self._pg
        self._bounds = pg.Rect(0, 0, *self.scene_size)
        pg.draw.rect(self.screen, ASK, (0, 0, *self.scene_size), 3)
        person = getattr(self.human, "driver_name", "you") == "you"
        self._banner("TAKE OVER? hold Space" if person else "TAKE OVER?", ASK, 0, self.scene_size[0], 3)
        if not was:
            self.asks += 1
            if self.beep is not None:
                self.beep.play()

    def _line(self, s: str, x: int, y: int, width: int, color=TEXT, font=None, bottom: int | None = None) -> int:
        """`s` wrapped to `width` at (x, y); returns the y below it. Lines that would end below
        `bottom` are not drawn (the return value then says where they would have ended)."""
        font = font or self.font
        bottom = self.size[1] if bottom is None else bottom
        for part in self._fit(font, s, width):
            h = font.get_linesize()
            if y + h <= bottom:
                surf = self._render(font, part, color)
                rect = self.screen.blit(surf, (x, y))
                self.text_rects.append((rect, part, self._bounds))
            y += h
        return y + 2

    def _fit(self, font, s: str, width: int) -> list[str]:
        key = ("fit", id(font), s, width)
        if key not in self._cache:
            self._cache[key] = fit_text(font, s, width)
        return self._cache[key]

    def _render(self, font, s: str, color):
        """`font.render`, remembered: the HUD draws mostly the same lines 60 times a second."""
        key = ("surf", id(font), s, color)
        if key not in self._cache:
            if len(self._cache) > 2000:
                self._cache.clear()
            self._cache[key] = font.render(s, True, color)
        return self._cache[key]

    def _banner(self, s: str, color, x: int, w: int, y: int) -> int:
        pg = self._pg
        surf = self.big.render(fit_text(self.big, s, w - 16)[0], True, (20, 20, 20))
        h = surf.get_height() + 12
        pg.draw.rect(self.screen, color, (x, y, w, h))
        rect = self.screen.blit(surf, (x + (w - surf.get_width()) // 2, y + 6))
        self.text_rects.append((rect, s, self._bounds))
        return y + h

    def _draw_preparing(self) -> None:
        pg, p = self._pg, self.preparing
        w, h = self.size
        x, width = 24, w - 48
        y = self._line(p["title"], x, h // 6, width, TEXT, self.big)
        now = time.perf_counter()
        for i, label in enumerate(p["labels"]):
            if i < len(p["times"]):
                y = self._line(f"done: {label} ({p['times'][i]:.1f} s)", x, y + 4, width, DIM)
            elif i == len(p["times"]):
                y = self._line(f"{label} ({now - p['t0']:.0f} s)", x, y + 4, width, PHASE_COLORS["compiling"])
            else:
                y = self._line(f"next: {label}", x, y + 4, width, DIM)
        bar = pg.Rect(x, y + 12, width, 10)  # indeterminate: a block sliding back and forth
        pg.draw.rect(self.screen, (70, 70, 80), bar, 1)
        k = (np.sin(now * 2.5) + 1) / 2
        pg.draw.rect(self.screen, PHASE_COLORS["compiling"], (bar.x + int(k * (bar.w - bar.w // 5)), bar.y, bar.w // 5, bar.h))
        self._line(f"step {min(len(p['times']) + 1, len(p['labels']))} of {len(p['labels'])}; the first episode "
                   "starts when this is done", x, bar.bottom + 10, width, DIM, self.small)

    def _draw_hud(self) -> None:
        pg, h, panel = self._pg, self.hud, self.panel
        pg.draw.rect(self.screen, PANEL_BG, panel)
        pad = 10
        x, w = panel.x + pad, panel.w - 2 * pad
        who = getattr(self.human, "driver_name", "you")
        if self._driving():
            y = self._banner(f"{who.upper()} DRIVE{'' if who == 'you' else 'S'}", PERSON, panel.x, panel.w, 0)
            hint = "release Space to hand back" if who == "you" else "the simulated supervisor took over"
        else:
            y = self._banner("AGENT DRIVES", AGENT, panel.x, panel.w, 0)
            hint = "hold Space to take over" if who == "you" else "the supervisor watches"
        y = self._line(hint, x, y + 2, w, DIM, self.small)
        # the key help is laid out first, from the bottom; the rest stops above it
        keys = self._key_help()
        key_lines = sum(len(self._fit(self.small, k, w)) for k in keys)
        key_top = panel.bottom - pad - key_lines * self.small.get_linesize() - 2 * len(keys)
        # inside `run_while` its own status (the between-episode work) says what is happening
        status = h.get("learner", "") if self.busy or self.learner_status is None else self.learner_status()
        sec = f" ({h['steps'] / h['hz']:.1f} s)" if h.get("hz") else ""
        y = self._line(f"episode {h['episode']}, step {h['steps']}{sec}", x, y + 4, w, bottom=key_top)
        y = self._line(f"supervised: {h['supervised']} steps this episode, {h['supervised_total']} in total",
                       x, y, w, bottom=key_top)
        rates = h["rates"][-40:]
        if rates:
            y = self._line(f"intervention rate: {rates[-1]:.0%} last episode, {np.mean(rates[-5:]):.0%} mean of "
                           f"last {min(len(rates), 5)}", x, y, w, bottom=key_top)
        # the learner and the frame rate come before the plot: they matter more
        if status:
            phase = status.split(":", 1)[0].split()[0] if status else ""
            y = self._line(f"learner: {status}", x, y, w, PHASE_COLORS.get(phase, (170, 220, 170)), bottom=key_top)
        fps = f"{self.fps():.0f} fps"
        if self.recorder is not None:
            fps += f", REC {self.recorder.path.name}: {self.recorder.frames} frames" + (" (full)" if self.recorder.full else "")
        y = self._line(fps, x, y, w, REC if self.recorder is not None else DIM, self.small, bottom=key_top)
        if self._notice is not None:
            if time.perf_counter() < self._notice[1]:
                y = self._line(self._notice[0], x, y, w, (200, 230, 160), self.small, bottom=key_top)
            else:
                self._notice = None
        if rates and len(rates) > 1:
            self._plot(rates, x, y + 2, w, key_top - 4)
        yy = key_top
        for k in keys:
            yy = self._line(k, x, yy, w, DIM, self.small)

    def _gauge(self) -> None:
        """The take-over risk along the scene's foot (the HUD panel has no line to spare at
        the smallest window): a bar that fills past its middle mark when a take-over is
        predicted within `ask_within` steps (`takeover_risk`), and its words beside it."""
        pg, f = self._pg, self.small
        if self._scene_surf is None:
            return
        sw, sh = self.scene_size
        strip = pg.Rect(0, sh - f.get_linesize() - 8, sw, f.get_linesize() + 8)
        self._bounds = pg.Rect(0, 0, sw, sh)
        pg.draw.rect(self.screen, PANEL_BG, strip)
        x = strip.x + 8
        if self.takeover is not None:
            k = self._prediction()
            near = k is not None and k <= self.ask_within
            bar = pg.Rect(x, strip.centery - 4, min(120, sw // 4), 8)
            pg.draw.rect(self.screen, (70, 70, 80), bar)
            fill = int(round(takeover_risk(k, self.ask_within) * bar.w))
            if fill:
                pg.draw.rect(self.screen, ASK if near else AGENT, (bar.x, bar.y, fill, bar.h))
            pg.draw.line(self.screen, TEXT, (bar.centerx, bar.y - 2), (bar.centerx, bar.bottom + 1))  # `ask_within`
            x = bar.right + 8
            text = "take-over prediction: none yet" if k is None else takeover_text(k)
            color = ASK if near else SAFE if k is not None and math.isinf(k) else TEXT if k is not None else DIM
        else:
            text, color = takeover_text(None, self.takeover_off), DIM
        self._line(self._fit(f, text, strip.right - 8 - x)[0], x, strip.y + 4, strip.right - 8 - x, color, f)

    def _key_help(self) -> list[str]:
        if getattr(self.human, "driver_name", "you") == "you":
            return ["Space (hold): take over; arrows: steer", "Enter: task done; P: pause",
                    f"{SCREENSHOT_KEY}: screenshot; Esc: quit"]
        return ["P: pause", f"{SCREENSHOT_KEY}: screenshot; Esc: quit"]

    def _plot(self, rates: list[float], x: int, top: int, w: int, bottom: int) -> None:
        """Supervised steps per episode (%), the last episodes, with labelled axes; drawn only
        where at least 40 px of plot fit."""
        pg, f = self._pg, self.small
        lh = f.get_linesize()
        y_label_w = f.size("100%")[0] + 4
        px, pw = x + y_label_w, w - y_label_w
        ptop, pbottom = top + lh + 2, bottom - lh - 2  # title above, the x axis's labels below
        if pbottom - ptop < 40 or pw < 60:
            return
        self._line("supervised steps per episode", x, top, w, DIM, f)
        ph = pbottom - ptop
        pg.draw.line(self.screen, DIM, (px, ptop), (px, pbottom))
        pg.draw.line(self.screen, DIM, (px, pbottom), (px + pw, pbottom))
        for frac, lab in ((1.0, "100%"), (0.0, "0%")):
            ty = pbottom - int(frac * ph)
            pg.draw.line(self.screen, DIM, (px - 3, ty), (px, ty))
            surf = self._render(f, lab, DIM)
            yy = min(max(ty - surf.get_height() // 2, ptop), pbottom - surf.get_height() // 2)
            self.text_rects.append((self.screen.blit(surf, (px - 4 - surf.get_width(), max(yy, top))), lab, self._bounds))
        first = self.hud["episode"] - len(rates)
        pts = [(px + int(i * (pw - 1) / (len(rates) - 1)), pbottom - int(r * ph)) for i, r in enumerate(rates)]
        pg.draw.aalines(self.screen, PERSON, False, pts)
        ly = pbottom + 2
        left, right = self._render(f, f"ep {max(first, 0)}", DIM), self._render(f, f"episode {self.hud['episode'] - 1}", DIM)
        self.text_rects.append((self.screen.blit(left, (px, ly)), f"ep {max(first, 0)}", self._bounds))
        if right.get_width() + left.get_width() + 8 <= pw:
            self.text_rects.append((self.screen.blit(right, (px + pw - right.get_width(), ly)), "episode", self._bounds))

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self._pg.display.quit()


class WatchedSupervisor(HumanSupervisor):
    """A simulated supervisor driving a teleop window (`reil teleop --supervisor simulated`: a
    demonstration, a recorded video): `inner` decides and acts, the keyboard only pauses, takes
    screenshots and quits (Space does nothing)."""

    driver_name = "supervisor"

    def __init__(self, inner, keyboard):
        super().__init__([keyboard])
        self.inner = inner
        self._driving = False

    def _driver(self):
        return self.inner if self._driving else None

    def between_episodes(self) -> None:
        """The last episode's take-over is over: the HUD says so until the next one."""
        self._driving = False

    def reset(self, obs, info=None) -> None:
        super().reset(obs, info)
        self._driving = False
        self.inner.reset(obs, info)

    def wants_control(self, obs, info=None) -> bool:
        was, self._driving = self._driving, bool(self.inner.wants_control(obs, info))
        self.takeovers += int(self._driving and not was)
        return self._driving

    def drive_asked(self, obs, info=None) -> bool:
        """reil-ask: the simulated supervisor drives when the agent asks (a person is only prompted)."""
        ok = bool(self.inner.drive_asked(obs, info))
        self.takeovers += int(ok and not self._driving)
        self._driving = self._driving or ok
        return ok

    def act(self, obs, info=None) -> np.ndarray:
        return self.inner.act(obs, info)

    def label(self, obs, info=None):
        return self.inner.label(obs, info)

    def task_done(self, obs, info=None) -> bool:
        return bool(self.inner.task_done(obs, info))

    @property
    def task_done_pending(self) -> bool:
        return False

    def close(self) -> None:
        super().close()
        self.inner.close()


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
        window.hud["hz"] = hz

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
def cartpole_scene(obs, env, size=(600, 400)):
    """The environment's own drawing (`draw_cartpole_surface`, also its rgb_array / human
    render) at the window's scene size."""
    from reil.envs.cartpole import draw_cartpole_surface

    return draw_cartpole_surface(np.asarray(obs), *size)


def nav_scene(obs, env, size=None) -> np.ndarray:
    """The environment's `view`: the camera frame the agent saw at this step, enlarged, beside
    the top-down map (the window scales it to its scene size)."""
    return env.unwrapped.view(np.asarray(obs, np.uint8))
