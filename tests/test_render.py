"""Rendering of the project's environments: both render modes pass Gymnasium's checker,
`RecordVideo` records them, the pole is one solid shape at any angle, and what the learner
observes is unchanged by rendering."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import reil  # noqa: F401
from reil.envs.cartpole import CART_SIZE_M, HALF_LENGTH, X_FAIL, draw_cartpole
from reil.envs.nav.env import VIEW_SIZE

CARTPOLE = "reil/ContinuousCartPole-v0"
NAV = "reil/NavObstacleAvoidance-v0"


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
def test_cartpole_passes_the_env_checker_in_both_render_modes(mode):
    env = gym.make(CARTPOLE, render_mode=mode)
    check_env(env.unwrapped, skip_render_check=False)
    env.reset(seed=0)
    out = env.render()
    if mode == "rgb_array":
        assert out.shape == (240, 400, 3) and out.dtype == np.uint8
    else:
        assert out is None
    env.close()


@pytest.mark.parametrize("mode", ["rgb_array", pytest.param("human", marks=pytest.mark.slow)])  # human: 2 fps, ~10 s
def test_nav_passes_the_env_checker_in_both_render_modes_and_renders_a_watchable_view(mode):
    env = gym.make(NAV, render_mode=mode)
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (30, 40, 3)  # the learner still sees the camera frame
    out = env.render()
    if mode == "rgb_array":
        assert out.shape == (VIEW_SIZE[1], VIEW_SIZE[0], 3) and out.dtype == np.uint8
        # the left half is the camera frame enlarged 8x: each of its pixels is an 8x8 block
        top = (VIEW_SIZE[1] - 240) // 2
        np.testing.assert_array_equal(out[top:top + 240:8, 0:320:8], obs)
    else:
        assert out is None
    env.close()


def test_rendering_leaves_the_observations_unchanged():
    plain, drawn = gym.make(NAV), gym.make(NAV, render_mode="rgb_array")
    a, _ = plain.reset(seed=3)
    b, _ = drawn.reset(seed=3)
    drawn.render()
    for _ in range(3):
        a = plain.step(np.array([0.1, 0.2], np.float32))[0]
        drawn.render()
        b = drawn.step(np.array([0.1, 0.2], np.float32))[0]
    np.testing.assert_array_equal(a, b)
    plain.close()
    drawn.close()


@pytest.mark.filterwarnings("ignore:os.fork")  # moviepy starts ffmpeg
@pytest.mark.parametrize("env_id,steps,size", [(CARTPOLE, 12, (240, 400)), (NAV, 3, VIEW_SIZE[::-1])])
def test_record_video_wrapper_records_every_frame_of_an_episode(tmp_path, env_id, steps, size):
    pytest.importorskip("moviepy", reason="gymnasium's RecordVideo needs moviepy (gymnasium[other])")
    import imageio.v2 as imageio

    env = gym.wrappers.RecordVideo(gym.make(env_id, render_mode="rgb_array", max_episode_steps=steps),
                                   str(tmp_path / "videos"), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.zeros(env.action_space.shape, np.float32))
        done = term or trunc
    env.close()
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1
    reader = imageio.get_reader(videos[0])
    n = sum(1 for _ in reader)
    frame = reader.get_data(0)
    reader.close()
    # the reset's frame and one per step; moviepy's frame timing drops the last one at 50 fps
    assert steps <= n <= steps + 1
    assert frame.shape[:2] == size


@pytest.mark.parametrize("size", [(400, 240), (600, 400)])  # the rgb_array size, the teleop window's scene
def test_the_pole_is_one_solid_shape_at_any_angle(size):
    for theta in np.linspace(-np.pi, np.pi, 73):  # every 5 degrees
        _check_pole(theta, *size)


def _check_pole(theta, w, h):
    from scipy import ndimage

    img = draw_cartpole(np.array([0.0, 0.0, theta, 0.0], np.float32), w, h).astype(int)
    pole = (np.abs(img[..., 0] - 200) < 40) & (np.abs(img[..., 1] - 120) < 40) & (img[..., 2] < 110)
    labels, n = ndimage.label(pole, structure=np.ones((3, 3)))
    sizes = ndimage.sum(pole, labels, range(1, n + 1))
    # one shape (an anti-aliased edge may leave a stray blended pixel, never a piece)
    assert sizes.max() >= 0.99 * pole.sum(), f"the pole is drawn in pieces at {np.degrees(theta):.1f} degrees: {sizes}"
    # no gap: every pixel along its axis, from the axle's edge to the tip, is the pole's colour
    scale = w / (2 * X_FAIL * 1.2)
    pivot = np.array([w / 2, round(h * 0.7) - CART_SIZE_M[1] * scale])
    length = 2 * HALF_LENGTH * scale
    axis = np.array([np.sin(theta), -np.cos(theta)])
    for s in np.arange(0.1 * length, length - 2, 1.0):
        x, y = np.round(pivot + s * axis).astype(int)
        if 0 <= y < h and 0 <= x < w:
            assert pole[y, x], f"a gap {s:.0f} px along the pole at {np.degrees(theta):.1f} degrees"
