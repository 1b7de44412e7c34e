"""The simulated CartPole supervisor of SPEC 3: a TD3 expert that drives only outside `D_good`.

`in_d_good` is pure comparisons, so it works on NumPy and JAX arrays (the vectorised benchmark
calls the same function). The expert checkpoint ships in `reil/supervisors/experts/` and is made
by `reil expert train cartpole`.
"""
from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

from reil.supervisors.base import Supervisor

X_GOOD = 2.0
X_DOT_GOOD = 3.0
THETA_GOOD = 12.0 * math.pi / 180.0
THETA_DOT_GOOD = 4.0

EXPERT_NAME = "cartpole_td3"


class DGood(NamedTuple):
    """The supervisor's rule: the acceptable box `D_good` and where a take-over ends.

    `handback` scales the box the state must re-enter before the supervisor hands back: 1 is
    SPEC 3 (hand back on the first step inside `D_good`); below 1 is hysteresis, a diagnostic
    of the protocol (`reil bench cartpole --handback`), not the paper's setting."""

    x: float = X_GOOD
    x_dot: float = X_DOT_GOOD
    theta: float = THETA_GOOD
    theta_dot: float = THETA_DOT_GOOD
    handback: float = 1.0


SPEC_D_GOOD = DGood()
# The paper's text (section "Simulated cartpole") bounds only the position and the angle,
# |s_1| < 2.0 and |s_3| < 12 pi / 180; SPEC 3 adds |x_dot| < 3.0 and |theta_dot| < 4.0.
PAPER_D_GOOD = DGood(x_dot=math.inf, theta_dot=math.inf)
D_GOOD_SETS = {"spec": SPEC_D_GOOD, "paper": PAPER_D_GOOD}
SPEC_RULE = {"d_good": "spec", "handback": 1.0}  # `make_d_good`'s arguments for SPEC 3's rule, as results record it


def make_d_good(d_good: str = "spec", handback: float = 1.0) -> DGood:
    """The named acceptable set `d_good` with a hand-back scale; a clear error for anything else."""
    if d_good not in D_GOOD_SETS:
        raise ValueError(f"unknown D_good {d_good!r}; choose from {', '.join(D_GOOD_SETS)}")
    handback = float(handback)
    if not 0.0 < handback <= 1.0:
        raise ValueError(f"the hand-back scale must be in (0, 1] (1 = SPEC 3), got {handback}")
    return D_GOOD_SETS[d_good]._replace(handback=handback)


def in_d_good(obs, d: DGood = SPEC_D_GOOD, scale: float = 1.0):
    """Inside `d` scaled by `scale` (SPEC 3's set: |x| < 2.0, |x_dot| < 3.0, |theta| < 12 deg,
    |theta_dot| < 4.0)."""
    return ((abs(obs[..., 0]) < scale * d.x) & (abs(obs[..., 1]) < scale * d.x_dot)
            & (abs(obs[..., 2]) < scale * d.theta) & (abs(obs[..., 3]) < scale * d.theta_dot))


def supervisor_drives(obs, driving, d: DGood = SPEC_D_GOOD):
    """Whether the supervisor drives in state `obs`, given whether it drove the step before:
    it takes over outside `D_good` and, once driving, keeps control until the state is inside
    `D_good` scaled by `d.handback`. The rule's one home: `DGoodSupervisor` and the vectorised
    benchmark both call it (bools for NumPy, JAX bool arrays inside `jit`)."""
    return (driving & ~in_d_good(obs, d, d.handback)) | (~driving & ~in_d_good(obs, d))


def expert_path(name: str = EXPERT_NAME) -> Path:
    return Path(str(resources.files("reil.supervisors") / "experts" / f"{name}.msgpack"))


def expert_record(path: str | Path | None = None) -> dict:
    """How results record the supervisor's expert: its checkpoint's path and SHA-256 (the hash
    decides whether two runs had the same expert). None: the shipped one."""
    import hashlib

    path = Path(path) if path is not None else expert_path()
    if not path.is_file():
        raise ValueError(f"no expert checkpoint at {path}")
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


# Results written before experts were recorded (up to 2026-12-15; the archived diagnostics) all had
# the first shipped expert, `reil expert train cartpole --seed 0`; its checkpoint is a test fixture.
FIRST_EXPERT = {"path": "tests/fixtures/first-expert.msgpack (shipped until 2026-12-15)",
                "sha256": "45947e112d18a72eb7259fedfbba45f7f71dce86e6256fec31de15bbf6eac86a"}


def expert_key(record: dict | None) -> str:
    """An expert's identity in results: its checkpoint's SHA-256, wherever the file lies. None
    (a results file from before experts were recorded) is the first shipped expert's."""
    return (record or FIRST_EXPERT)["sha256"]


def same_expert(a: dict | None, b: dict | None) -> bool:
    return expert_key(a) == expert_key(b)


def is_shipped_expert(record: dict | None) -> bool:
    return expert_key(record) == expert_record()["sha256"]


def supervisor_record(rule: dict | None = None, expert: str | Path | None = None) -> dict:
    """What a `reil train` run records of its supervisor (run.json "supervisor"): the rule
    (`make_d_good`'s arguments over SPEC 3's) and `expert_record` of its expert (default the
    shipped one). A bad rule or a missing checkpoint is a clear error, before anything is written."""
    rule = {**SPEC_RULE, **(rule or {})}
    make_d_good(**rule)
    record = {"d_good": rule["d_good"], "handback": float(rule["handback"]),
              "expert": expert_record(Path(expert).resolve() if expert is not None else None)}
    check_expert(record["expert"]["path"])
    return record


def check_expert(path: str | Path) -> None:
    """The checkpoint at `path` loads and maps a CartPole state to one action in [-1, 1] shape:
    a ValueError line otherwise (a file that is no policy, or another task's)."""
    policy = ExpertPolicy(path)  # a corrupt file or missing metadata: its own ValueError / FileNotFoundError
    try:
        action = policy(np.zeros(4, np.float32))
    except Exception as e:  # noqa: BLE001 - any failure to act means the checkpoint is not a CartPole policy
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ValueError(f"expert checkpoint {path} does not act on CartPole's 4 state variables: {first}") from None
    if np.shape(action) != (1,) or not np.all(np.isfinite(action)):
        raise ValueError(f"expert checkpoint {path} must give one finite action per CartPole state, got {action!r}")


def run_supervisor(record: dict | None, expert: str | Path | None = None) -> "DGoodSupervisor":
    """The supervisor of a `reil train` run from what its run.json records (`{**rule, "expert":
    expert_record}`; None: a run from before runs recorded it, SPEC 3's rule and the first
    expert), its expert found by `resolve_expert`."""
    record = record or {**SPEC_RULE, "expert": FIRST_EXPERT}
    return DGoodSupervisor(ExpertPolicy(resolve_expert(record, expert)), make_d_good(record["d_good"], record["handback"]))


def resolve_expert(record: dict | None, expert: str | Path | None = None) -> Path:
    """Where the expert a run recorded lies now: `expert` if given, else its recorded path or the
    shipped one; its SHA-256 must be the recorded one, so a run never changes supervisor half-way,
    e.g. after an upgrade ships another expert."""
    record = record or {**SPEC_RULE, "expert": FIRST_EXPERT}
    want = record["expert"]
    candidates = [Path(expert)] if expert is not None else [Path(want["path"]), expert_path()]
    for path in candidates:
        if path.is_file() and expert_record(path)["sha256"] == want["sha256"]:
            return path
    where = f"{expert} is another" if expert is not None else "the shipped expert is now another one"
    raise ValueError(f"this run's supervisor used the expert with SHA-256 {want['sha256'][:12]}... "
                     f"({want['path']}), and {where}; give its checkpoint with --expert PATH to continue")


class ExpertPolicy:
    """A deterministic MLP actor loaded from a checkpoint written by `save_policy`."""

    def __init__(self, path: str | Path | None = None):
        from reil.models.policy import load_policy

        path = Path(path) if path is not None else expert_path()
        self.params, self.meta, self._act = load_policy(path)

    def __call__(self, obs) -> np.ndarray:
        return np.asarray(self._act(self.params, np.asarray(obs, np.float32)))


class DGoodSupervisor(Supervisor):
    """Takes over on leaving `D_good`, hands back on the first step back inside (SPEC 3), or
    later with a hand-back scale below 1 (`supervisor_drives`)."""

    def __init__(self, policy=None, d_good: DGood = SPEC_D_GOOD):
        self.policy = policy if policy is not None else ExpertPolicy()
        self.d_good = d_good
        self.driving = False

    def reset(self, obs, info=None):
        self.driving = False

    def wants_control(self, obs, info=None) -> bool:
        self.driving = bool(supervisor_drives(np.asarray(obs), np.bool_(self.driving), self.d_good))
        return self.driving

    def drive_asked(self, obs, info=None) -> bool:
        self.driving = True  # the rule's memory is who drove, as the engine's `drives(next_obs, f_demo)`
        return True

    def act(self, obs, info=None):
        return self.policy(obs)

    def label(self, obs, info=None):
        return self.policy(obs)
