"""The navigation family's settings and command-line options: `NavSettings` (everything that
decides a navigation learner and protocol besides the algorithm), its presets, the task names,
and the options every navigation command shares. Kept apart from `reil.protocols.nav` so that a
command builds its parser without importing JAX (`reil --help` answers at once)."""
from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field
from typing import ClassVar, Literal, Sequence, get_args

from reil.algorithms.config import ReILConfig, typed_overrides
from reil.algorithms.fields import coerce_fields, field_types, unknown_names

NAV_ENVS = {"oa": "reil/NavObstacleAvoidance-v0", "th": "reil/NavTargetHitting-v0"}
OBS_SHAPE = (30, 40, 3)
MAX_STEPS = 75
TF_THRESHOLD = 0.5
Demo = Literal["last-success", "expert", "none"]
DEMO_CHOICES = get_args(Demo)
TEACHABLE_DEMOS = ("last-success", "none")
"""What a run without the simulated supervisor's demonstrations can use (teleop, record, offline)."""
PROTOCOLS = ("online", "teleop", "record", "offline")
MEMORY_CAPACITY = 100
"""Sequences a teleop / record run keeps (a ring beyond; SPEC 4's online runs have 100 episodes)."""

PRESETS: dict[str, dict] = {
    "paper": {},
    # Sizes meant for a CPU, those of docs/results/nav (the paper's need a GPU: about 5 s a
    # minibatch here). With these the offline BC probe learns the supervisor's speed in about 50
    # updates; between episodes the paper's 10 epochs are 10 minibatch updates while the memory
    # holds up to 8 episodes. `chunk_blocks=1`: a chunk is rounded up to whole blocks, so larger
    # chunks would train more than the schedule asks for.
    "cpu": dict(latent=16, tc_length=8, tc_filters=8, critic_hidden=16, batch_size=8, chunk_blocks=1),
}


@dataclass(frozen=True)
class NavSettings:
    """Everything that decides a navigation learner and protocol, besides the algorithm.
    Defaults are the paper's (SPEC 4, 5: the "paper" preset); `from_preset("cpu")` the CPU sizes.
    Recorded with every result and run directory."""

    latent: int = 100
    """Width of MimeticSNAIL's latent features."""
    tc_length: int = 75
    """Length of the TCBlock (dilated causal convolutions over the sequence)."""
    tc_filters: int = 30
    """Filters of each TCBlock layer."""
    critic_hidden: int = 100
    """Width of the critic heads."""
    batch_size: int = 32
    """Sequences per minibatch (the learner's `batch_size`)."""
    epochs_per_episode: int = 10
    """Passes over the sequence memory after each episode (the learner's `epochs_per_episode`)."""
    prev_action: bool = False
    """Does feeding the executed `a_{t-1}` beside `f_demo_{t-1}` help the policy? The paper's
    MimeticSNAIL feeds `f_demo_{t-1}` only (False); no committed run has tried True."""
    chunk_blocks: int = 4
    """TD3 blocks per compiled training call; the number of chunks splits the PRNG key."""
    length_buckets: int = 1
    """Updates compute over their minibatch cut after its longest sequence, rounded up to one of
    this many lengths (`SequenceLearner.length_buckets`; 1: the whole 151-frame slots). The same
    maths on fewer frames, but each cut length compiles once, and a minibatch is cut only as far
    as its longest sequence. On a finished 100-episode TH memory 8 lengths take 0.69 of the time
    per block, after 108 s of compiling; on OA every draw needs all 151 frames. It stays opt-in:
    the cuts change rounding, so the default keeps committed results reproducible (docs/snail.md)."""
    bc_form: Literal["squared", "euclidean"] = "squared"
    """The actor loss's BC error: the paper's `||pi(s) - a||^2`, or the authors' unsquared
    `||pi(s) - a||` in m/s and rad/s (`SequenceLearner.bc_form` cites their code)."""
    critic_action: Literal["scaled", "raw"] = "scaled"
    """The critics' query action scaled to [-1, 1] (ours), or raw as the authors' critic takes it;
    scaling multiplies `dQ/da` by 10 for `v` and 2.5 for `omega` (`SequenceLearner.critic_action`)."""
    schedule: Literal["td3", "authors"] = "td3"
    """The between-episode updates: TD3 blocks over uniform minibatches (SPEC 4), or the authors'
    epochs, every stored sequence visited per epoch with a recency decay, an actor update after
    every critic update (`SequenceLearner.schedule`; with `batch_size=1`, theirs exactly)."""
    replay_decay: float = 0.005
    """The "authors" schedule's recency decay: a sequence's `v`-th revisit is kept with
    probability `exp(-replay_decay v)` (their `run_decay: -0.005`)."""
    demo: Demo = "last-success"
    """What conditions an episode: the last successful one, an expert demonstration, or none."""
    max_steps: int = MAX_STEPS
    """Steps of an episode, at most the environments' limit."""
    predictor: bool = True
    """Score the critic's take-over predictor on every online episode with a critic.
    `reil.protocols.nav.predictor_record`: one forward pass over the episode before its updates,
    its per-step `min_i Q_i(s, pi(s))` and confusion counts in the episode's row. It reads the
    learner and changes nothing it does; at the cpu sizes it costs a median 0.05 s an episode
    (`predictor_wall_s`), 0.2% of an episode with its updates (docs/results/nav/README.md)."""
    config: dict = field(default_factory=dict)
    """Other `ReILConfig` fields, over the paper's navigation table (`--set alpha=0.1`)."""

    SPEED_ONLY: ClassVar[tuple[str, ...]] = ("length_buckets", "predictor")
    """Settings that change how fast a run goes or what it measures, not the protocol, so a run may
    be continued with other values (`online_run_dir`) and merged into one table (`reil bench nav
    --merge`). length_buckets only skips padding; predictor only reads the learner. Not
    chunk_blocks: the number of chunks sets how the PRNG key is split, so it changes which
    minibatches are drawn."""

    @classmethod
    def protocol(cls, settings: dict) -> dict:
        """A settings dict (`to_dict`) without the `SPEED_ONLY` ones: what decides which run it is."""
        return {k: v for k, v in settings.items() if k not in cls.SPEED_ONLY}

    @classmethod
    def from_preset(cls, preset: str = "paper", **overrides) -> "NavSettings":
        """A preset with field overrides; a `ReILConfig` field goes into `config` (one namespace
        for `--set`: every sequence-learner and config field)."""
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
        own = {f.name for f in dataclasses.fields(cls)} - {"config"}
        config_fields = {f.name for f in dataclasses.fields(ReILConfig)} - {"algo"}
        if "algo" in overrides:
            typed_overrides(overrides)  # its one-line message: the algorithm is named with --algo
        unknown = set(overrides) - own - config_fields
        if unknown:
            raise ValueError(unknown_names(unknown, own | config_fields, "navigation setting"))
        mine = {k: v for k, v in overrides.items() if k in own}
        config = {k: v for k, v in overrides.items() if k not in own}
        return cls(**{**PRESETS[preset], **mine, "config": config})

    @classmethod
    def from_dict(cls, d: dict) -> "NavSettings":
        return cls(**d)

    def __post_init__(self):
        # every value as its field's type (`reil.algorithms.fields`), the learner's fields too
        for name, value in coerce_fields(type(self), {n: getattr(self, n) for n in field_types(type(self))},
                                         what="navigation setting").items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "config", typed_overrides(self.config))
        for name in ("latent", "tc_length", "tc_filters", "critic_hidden", "batch_size", "chunk_blocks",
                     "length_buckets", "max_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.replay_decay < 0:
            raise ValueError(f"replay_decay must be >= 0, got {self.replay_decay}")
        if self.schedule == "authors" and self.length_buckets > 1:
            raise ValueError("schedule='authors' computes over whole sequences: length_buckets must be 1")
        if self.epochs_per_episode < 0:
            raise ValueError(f"epochs_per_episode must be >= 0, got {self.epochs_per_episode}")
        if self.max_steps > MAX_STEPS:
            raise ValueError(f"max_steps must be <= the environments' limit {MAX_STEPS}, got {self.max_steps}")

    @property
    def seq_len(self) -> int:
        # a demonstration is itself at most one episode long
        demo = 0 if self.demo == "none" else self.max_steps
        return demo + self.max_steps + 1

    def is_paper(self) -> bool:
        """The paper's learner, schedule and episode length (how updates are chunked and what is
        measured aside)."""
        paper = NavSettings(demo=self.demo, chunk_blocks=self.chunk_blocks, length_buckets=self.length_buckets,
                            predictor=self.predictor)
        return self == paper

    def to_dict(self) -> dict:
        return asdict(self)


def parse_tasks(text: str | Sequence[str]) -> tuple[str, ...]:
    """`"oa,th"` / `"nav-oa"` / `["oa"]` as short task names, checked."""
    items = text.split(",") if isinstance(text, str) else list(text)
    tasks = tuple(t.strip().removeprefix("nav-") for t in items if t.strip())
    bad = [t for t in tasks if t not in NAV_ENVS]
    if not tasks or bad:
        raise ValueError(f"unknown navigation task(s) {', '.join(bad) or repr(text)}; choose from {', '.join(NAV_ENVS)}")
    return tasks


def task_name(tasks: Sequence[str]) -> str:
    """`run.json`'s `task`: `nav-oa`, or `nav-oa,nav-th` for a multi-task run."""
    return ",".join(f"nav-{t}" for t in tasks)


# The navigation learner's options, the same in every command that makes a navigation learner
# (`reil train nav-oa|nav-th`, `reil train --offline`, `reil teleop nav`, `reil record nav-oa`,
# `reil bench nav`, `reil run --tasks`): a preset (`PRESETS`), a flag per size, and
# `--set KEY=VALUE` for every other `NavSettings` or `ReILConfig` field. Here, below the
# commands and the benchmark, so that both build them from the settings they describe.
SIZE_FLAGS = ("latent", "tc_length", "tc_filters", "critic_hidden", "batch_size", "epochs_per_episode",
              "chunk_blocks", "length_buckets")


def add_nav_options(p, *, preset: str, demos=None, with_set: bool = False, preset_help: str | None = None) -> None:
    """`--preset` (default `preset`), the size flags (unset: the preset's) and `--demo`;
    `with_set`: also `--set` (commands that have no `--set` of their own)."""
    g = p.add_argument_group("navigation learner (a new run; a resumed run directory keeps its own)")
    g.add_argument("--preset", choices=tuple(PRESETS), default=None,
                   help=f"model sizes: the paper's or the CPU ones of docs/results/nav (unset: {preset_help or preset})")
    p.set_defaults(nav_default_preset=preset)
    g.add_argument("--latent", type=int, default=None, help="latent width (paper 100, cpu 16)")
    g.add_argument("--tc-length", type=int, default=None, help="TCBlock length (paper 75, cpu 8)")
    g.add_argument("--tc-filters", type=int, default=None, help="TCBlock filters (paper 30, cpu 8)")
    g.add_argument("--critic-hidden", type=int, default=None, help="critic head width (paper 100, cpu 16)")
    g.add_argument("--batch-size", type=int, default=None, help="sequences per minibatch (paper 32, cpu 8)")
    g.add_argument("--epochs-per-episode", type=int, default=None, help="passes over the memory after an episode (10)")
    g.add_argument("--chunk-blocks", type=int, default=None, help="TD3 blocks per compiled training call (paper 4, cpu 1)")
    g.add_argument("--length-buckets", type=int, default=None,
                   help="updates skip the padding after a minibatch's longest sequence, cut to one of this many "
                        "lengths (1: never; docs/snail.md)")
    g.add_argument("--demo", choices=tuple(demos or DEMO_CHOICES), default=None,
                   help="what conditions an episode (reil.protocols.nav; default last-success)")
    if with_set:
        g.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="any NavSettings or ReILConfig field, e.g. --set alpha=0.1 --set max_steps=40")
        g.add_argument("--config", metavar="FILE", default=None,
                       help="a JSON or YAML mapping of NavSettings / ReILConfig fields (`reil config show --family "
                            "nav`); --set wins over it")


def nav_settings(args, default_preset: str | None = None, defaults: dict | None = None, **fixed):
    """The `NavSettings` the options name: the preset (`--preset`, else `default_preset`, else the
    command's), then the command's `defaults`, then `--config` and `--set`, then the size flags and `fixed`."""
    from reil.errors import UserError, config_overrides

    over = config_overrides(getattr(args, "config", None), getattr(args, "set", None))  # --set wins
    for name in (*SIZE_FLAGS, "demo"):
        v = getattr(args, name, None)
        if v is not None:
            over[name] = v
    try:
        return NavSettings.from_preset(args.preset or default_preset or args.nav_default_preset,
                                       **{**(defaults or {}), **over, **fixed})
    except (TypeError, ValueError) as e:
        raise UserError(str(e)) from None


def given_nav_options(args) -> list[str]:
    """The navigation options given on the command line (a resumed run refuses them)."""
    names = ["preset", *SIZE_FLAGS, "demo"]
    return [f"--{n.replace('_', '-')}" for n in names if getattr(args, n, None) is not None]
