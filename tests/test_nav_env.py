"""The simulated navigation robot: environments, low-level controller, simulated supervisor."""
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from reil.envs import nav as nav_pkg  # noqa: E402
from reil.envs.nav import control  # noqa: E402
from reil.envs.nav.env import (MAX_EPISODE_STEPS, NavObstacleAvoidanceEnv,  # noqa: E402
                               NavTargetHittingEnv)
from reil.supervisors.nav import (BOUNDS, NavSupervisor, NavSupervisorConfig, broken_bounds, expert_action, in_d_good,  # noqa: E402
                                 takeovers, waypoint_progress)

ENVS = {"oa": NavObstacleAvoidanceEnv, "th": NavTargetHittingEnv}
# paper episode lengths (SPEC 4): OA about 35-46, TH about 17-23
EXPERT_LENGTHS = {"oa": (35, 46), "th": (17, 23)}


@pytest.fixture(scope="module")
def envs():
    made = {k: cls(render_mode="rgb_array") for k, cls in ENVS.items()}
    yield made
    for e in made.values():
        e.close()


def run_expert(env, seed):
    obs, info = env.reset(seed=seed)
    rewards = []
    while True:
        obs, r, term, trunc, info = env.step(expert_action(info))
        rewards.append(r)
        if term or trunc:
            return info, rewards, term, trunc


# ---- environment contract ---------------------------------------------------------------

@pytest.mark.parametrize("env_id", list(nav_pkg.ENV_IDS))
def test_registered_envs_pass_gymnasium_env_checker(env_id):
    nav_pkg.register_nav()
    nav_pkg.register_nav()  # idempotent
    env = gym.make(env_id, render_mode="rgb_array")
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS == nav_pkg.MAX_EPISODE_STEPS
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (30, 40, 3) and obs.dtype == np.uint8
    assert env.render().shape == (320, 640, 3)  # the watchable view: the camera enlarged beside the top-down map
    env.close()


@pytest.mark.parametrize("task", ["oa", "th"])
def test_reset_is_deterministic_per_seed_and_varies_across_seeds(envs, task):
    env = envs[task]
    key = "obstacle" if task == "oa" else "target"
    runs = []
    for seed in (7, 7, 8):
        obs, info = env.reset(seed=seed)
        frames = [obs]
        for a in ([0.1, 0.3], [0.05, -0.4], [0.1, 0.0]):
            frames.append(env.step(np.array(a, dtype=np.float32))[0])
        runs.append((np.stack(frames), info[key], env.pose()))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1]) and runs[0][2] == runs[1][2]
    assert not np.allclose(runs[0][1], runs[2][1])


@pytest.mark.parametrize("task", ["oa", "th"])
def test_info_exposes_privileged_state(envs, task):
    _, info = envs[task].reset(seed=0)
    for k in ("task", "x", "y", "yaw", "v", "omega", "goal", "room", "robot_radius", "success", "failure"):
        assert k in info
    extra = ("obstacle", "obstacle_radius", "goal_x") if task == "oa" else ("target", "target_radius")
    assert all(k in info for k in extra)
    assert info["success"] is False and info["failure"] == ""


def test_driving_straight_into_the_obstacle_terminates_as_failure(envs):
    env = envs["oa"]
    env.reset(seed=3)
    for _ in range(MAX_EPISODE_STEPS):
        _, r, term, trunc, info = env.step(np.array([0.1, 0.0], dtype=np.float32))
        if term or trunc:
            break
    assert term and not trunc
    assert info["failure"] == "obstacle" and not info["success"]
    assert r == 1.0
    # the contact is physical: the chassis stopped at the obstacle's surface, not inside it
    gap = math.hypot(*(info["obstacle"] - [info["x"], info["y"]])) - info["obstacle_radius"] - info["robot_radius"]
    assert -0.01 < gap < 0.01


def test_reversing_into_the_back_wall_terminates_as_failure(envs):
    env = envs["th"]
    env.reset(seed=0)
    for _ in range(20):
        _, r, term, trunc, info = env.step(np.array([-0.1, 0.0], dtype=np.float32))
        if term:
            break
    assert term and info["failure"] == "wall" and not info["success"]


def test_episode_truncates_at_75_steps_when_standing_still(envs):
    env = envs["th"]
    env.reset(seed=0)
    for t in range(1, MAX_EPISODE_STEPS + 1):
        _, r, term, trunc, _ = env.step(np.zeros(2, dtype=np.float32))
        assert not term and r == 1.0
        assert trunc == (t == MAX_EPISODE_STEPS)


def test_out_of_range_actions_are_clipped_to_the_speed_bounds(envs):
    env = envs["th"]
    env.reset(seed=0)
    for _ in range(4):
        _, _, _, _, info = env.step(np.array([5.0, 0.0], dtype=np.float32))
    assert info["v"] == pytest.approx(0.1, abs=0.005)


def test_top_down_map_is_an_rgb_image(envs):
    envs["oa"].reset(seed=0)
    img = envs["oa"].top_down_map(160)
    assert img.shape == (160, 160, 3) and img.dtype == np.uint8 and img.std() > 0


# ---- low-level controller -----------------------------------------------------------------

def _params():
    return control.DriveParams(wheel_radius=0.033, track=0.13, dt=0.01, u_max=0.05)


def test_body_to_wheels_and_back_is_identity():
    p = _params()
    for v, w in [(0.1, 0.0), (0.0, 0.4), (-0.07, 0.25)]:
        assert control.wheels_to_body(*control.body_to_wheels(v, w, p), p) == pytest.approx((v, w))


def test_drive_step_is_quiet_on_target_and_winds_up_no_further_than_the_motor_limit():
    p = _params()
    wl, wr = control.body_to_wheels(0.1, 0.2, p)
    s, ul, ur = control.drive_step(p, control.DriveState(), 0.1, 0.2, wl, wr)
    assert (ul, ur) == (0.0, 0.0) and s == control.DriveState()
    s = control.DriveState()
    for _ in range(10_000):  # wheels blocked: the error never goes away
        s, ul, ur = control.drive_step(p, s, 0.1, 0.0, 0.0, 0.0)
    assert s.int_left == pytest.approx(p.u_max) and ul == pytest.approx(p.u_max)


def test_outer_loop_corrects_a_wheel_speed_difference_in_opposite_directions():
    p = _params()
    wl, wr = control.body_to_wheels(0.1, 0.0, p)
    # both wheels at the right mean speed, but turning left: the outer loop pushes them apart
    _, ul, ur = control.drive_step(p, control.DriveState(), 0.1, 0.0, wl - 0.5, wr + 0.5)
    assert ul > 0 > ur


@pytest.mark.parametrize("v,omega", [(0.1, 0.0), (0.05, 0.3), (0.0, -0.4), (-0.05, 0.2)])
def test_low_level_controller_tracks_body_velocity_in_steady_state(envs, v, omega):
    """Tolerance: within 5 mm/s and 0.02 rad/s after 2 s (4 agent steps) of a constant command."""
    env = envs["th"]
    env.reset(seed=0)
    for _ in range(6):
        _, _, term, _, info = env.step(np.array([v, omega], dtype=np.float32))
        assert not term
    assert info["v"] == pytest.approx(v, abs=0.005)
    assert info["omega"] == pytest.approx(omega, abs=0.02)


# ---- simulated supervisor -----------------------------------------------------------------

@pytest.mark.parametrize("task", ["oa", "th"])
def test_expert_alone_succeeds_in_paper_episode_lengths(envs, task):
    lo, hi = EXPERT_LENGTHS[task]
    sup = NavSupervisor()
    for seed in range(5):
        info, rewards, term, trunc = run_expert(envs[task], seed)
        assert term and not trunc and info["success"], (seed, info["failure"])
        assert lo <= len(rewards) <= hi, (seed, len(rewards))
        assert sup.task_done(None, info)
        # universal reward: 1 until the successful last step, 2 / (1 - 0.95) = 40 on it
        assert rewards[:-1] == [1.0] * (len(rewards) - 1) and rewards[-1] == pytest.approx(40.0)


def test_task_done_is_false_before_the_goal(envs):
    _, info = envs["oa"].reset(seed=0)
    assert not NavSupervisor().task_done(None, info)


def _oa_state(**kw):
    s = {"task": "oa", "x": -0.4, "y": 0.0, "yaw": 0.0, "goal": np.array([0.9, 0.0]), "goal_x": 0.9,
         "obstacle": np.array([0.1, 0.0]), "obstacle_radius": 0.08, "robot_radius": 0.1,
         "room": np.array([-1.2, 1.3, -0.6, 0.6])}
    s.update(kw)
    return s


VIA = math.atan2(0.3, 0.5)  # bearing of the via point beside the obstacle from (-0.4, 0)


def test_supervisor_takes_over_on_a_collision_course_and_not_in_a_good_state():
    sup = NavSupervisor()
    sup.reset(None, None)
    # 0.5 m from the obstacle, heading for the gap beside it: good
    assert not sup.wants_control(None, _oa_state(yaw=VIA))
    # heading straight at it, 0.12 m of free space left: bad
    assert sup.wants_control(None, _oa_state(x=-0.2, yaw=0.0))


def test_supervisor_hands_back_only_inside_the_tighter_bounds():
    sup = NavSupervisor()
    sup.reset(None, None)
    assert sup.wants_control(None, _oa_state(yaw=VIA + math.radians(90)))  # turned far off course
    # 45 deg off the via point: inside the take-over bound, outside the hand-back bound
    between = _oa_state(yaw=VIA + math.radians(45))
    assert in_d_good(between) and not in_d_good(between, strict=True)
    assert sup.wants_control(None, between)  # keeps control
    assert not sup.wants_control(None, _oa_state(yaw=VIA))  # hands back
    assert not sup.wants_control(None, between)  # and does not take over again there


def test_supervisor_label_is_its_controller_action_on_agent_steps_too():
    sup = NavSupervisor()
    s = _oa_state(yaw=VIA)
    assert not sup.wants_control(None, s)
    assert np.array_equal(sup.label(None, s), expert_action(s))
    a = sup.label(None, s)
    assert a.shape == (2,) and abs(a[0]) <= 0.1 and abs(a[1]) <= 0.4


@pytest.mark.parametrize("task,agent_action", [("oa", (0.1, 0.0)), ("th", (0.1, 0.3))])
def test_supervisor_rescues_a_bad_agent_and_hands_back(envs, task, agent_action):
    env, sup = envs[task], NavSupervisor()
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        sup.reset(obs, info)
        flags = []
        while True:
            f = sup.wants_control(obs, info)
            flags.append(f)
            a = sup.act(obs, info) if f else np.array(agent_action, dtype=np.float32)
            obs, _, term, trunc, info = env.step(a)
            if term or trunc:
                break
        assert info["success"], (seed, info["failure"])
        assert any(flags) and not all(flags)
        # at least one hand-back: a supervised step followed by an agent step
        assert any(a and not b for a, b in zip(flags, flags[1:]))


def _drive_with(env, sup, seed, agent):
    """One supervised episode; returns the flags and the poses (x, y) of the states they were
    decided on."""
    obs, info = env.reset(seed=seed)
    sup.reset(obs, info)
    flags, poses, infos = [], [], []
    while True:
        f = sup.wants_control(obs, info)
        flags.append(f)
        poses.append((info["x"], info["y"]))
        infos.append(info)
        a = sup.act(obs, info) if f else agent(info)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            return flags, poses, infos, info


@pytest.mark.parametrize("task", ["oa", "th"])
def test_supervisor_takes_over_a_robot_that_stands_still_and_hands_back_once_it_moves_well(envs, task):
    c = NavSupervisorConfig()
    k = c.progress_steps
    for seed in range(2):
        sup = NavSupervisor()
        flags, poses, infos, _ = _drive_with(envs[task], sup, seed, lambda info: np.zeros(2, np.float32))
        # the start is good, a still robot has made no progress once the window is full
        assert not any(flags[:k]) and flags[k], flags[:k + 1]
        backs = [t for t in range(1, len(flags)) if flags[t - 1] and not flags[t]]
        assert backs, flags
        for t in backs:  # handed back only inside the tight progress bound
            assert waypoint_progress(infos[t], poses[t - k], c) >= c.hand_progress
        # and taken over again after the agent stalls once more
        assert any(flags[t] for t in range(backs[0] + 1, len(flags)))


@pytest.mark.parametrize("task", ["oa", "th"])
def test_supervisor_never_takes_over_from_an_agent_that_drives_like_the_expert(envs, task):
    for seed in range(3):
        flags, _, _, last = _drive_with(envs[task], NavSupervisor(), seed, expert_action)
        assert not any(flags) and last["success"], (seed, flags)


def test_progress_history_is_fed_once_per_step_and_cleared_at_reset():
    k = NavSupervisorConfig().progress_steps
    still = [_oa_state(yaw=VIA, t=t) for t in range(k + 1)]
    sup = NavSupervisor()
    sup.reset(None, None)
    for s in still[:k]:
        for _ in range(3):  # asked again on the same step, plus act / label / task_done: no advance
            assert not sup.wants_control(None, s)
            sup.act(None, s), sup.label(None, s), sup.task_done(None, s)
    assert sup.wants_control(None, still[k])  # k steps without progress
    sup.reset(None, None)
    assert not any(sup.wants_control(None, s) for s in still[:k])
    # the same k steps covering 0.12 m towards the via point: no take-over
    sup.reset(None, None)
    moving = [_oa_state(x=-0.4 + 0.04 * t * math.cos(VIA), y=0.04 * t * math.sin(VIA), yaw=VIA, t=t)
              for t in range(k + 1)]
    assert not any(sup.wants_control(None, s) for s in moving)


def test_driving_away_from_the_waypoint_breaks_d_good():
    s = _oa_state(yaw=VIA)
    assert waypoint_progress(s, (-0.45, 0.0)) > 0 > waypoint_progress(s, (-0.35, 0.0))
    assert in_d_good(s) and in_d_good(s, progress=0.05) and not in_d_good(s, progress=-0.05)
    assert not in_d_good(s, strict=True, progress=0.05)  # moving, but not yet well enough to hand back


def test_broken_bounds_names_what_breaks_d_good():
    assert broken_bounds(_oa_state(yaw=VIA)) == []
    assert broken_bounds(_oa_state(yaw=VIA + math.radians(90))) == ["heading"]
    assert "collision_course" in broken_bounds(_oa_state(x=-0.2, yaw=0.0))
    assert broken_bounds(_oa_state(yaw=VIA), progress=0.0) == ["progress"]
    between = _oa_state(yaw=VIA + math.radians(45))  # inside the take-over bounds, not the hand-back ones
    assert broken_bounds(between) == [] and broken_bounds(between, strict=True) == ["heading"]
    assert set(BOUNDS) >= set(broken_bounds(_oa_state(x=-0.2, y=0.55, yaw=VIA + 2.0), progress=-0.1))


class _Constant:
    def __init__(self, action):
        self.action = np.asarray(action, np.float32)

    def reset(self):
        pass

    def act(self, obs):
        return self.action


@pytest.mark.parametrize("action,cause", [((0.0, 0.0), "progress"), ((0.1, 0.4), "heading")])  # still; circling
def test_takeovers_of_a_recorded_episode_say_when_how_long_and_why(envs, action, cause):
    from reil.interaction.loop import run_episode

    ep = run_episode(envs["th"], _Constant(action), NavSupervisor(), seed=0, max_steps=75, keep_info=True)
    flags = [s.f_demo for s in ep.steps]
    events = takeovers([s.info for s in ep.steps], flags)
    assert events and sum(e["steps"] for e in events) == ep.supervised_steps
    for e in events:  # each event is a maximal run of supervised steps
        assert all(flags[e["start"]:e["start"] + e["steps"]]) and (e["start"] == 0 or not flags[e["start"] - 1])
        assert e["why"] and set(e["why"]) <= set(BOUNDS)
    if cause == "progress":  # a still robot: taken over once the 3-step window is full, for no progress
        assert events[0]["start"] == NavSupervisorConfig().progress_steps and events[0]["why"] == ["progress"]
    assert any(cause in e["why"] for e in events)


def test_a_straight_driver_passes_the_target_and_is_turned_back_once_for_heading(envs):
    """The pattern of ReIL's later TH episodes (docs/results/nav/README.md): full speed straight
    ahead, one heading take-over of 7 steps once the target is passed."""
    from reil.interaction.loop import run_episode

    ep = run_episode(envs["th"], _Constant((0.1, 0.0)), NavSupervisor(), seed=0, max_steps=75, keep_info=True)
    assert takeovers([s.info for s in ep.steps], [s.f_demo for s in ep.steps]) == [
        {"start": 16, "steps": 7, "why": ["heading"]}]
    assert len(ep.steps) == 26 and ep.steps[-1].info["success"]
