"""Saving and loading a stand-alone acting policy (an `Actor`'s parameters plus its shape),
e.g. the shipped CartPole expert. The file is msgpack (Flax serialisation) with a JSON sidecar."""
from __future__ import annotations

import json
from pathlib import Path

import flax.serialization
import jax
import numpy as np

from reil.models.mlp import Actor


def actor_meta(actor: Actor, **extra) -> dict:
    """A checkpoint's metadata for `actor` (what `actor_from_meta` rebuilds it from), plus `extra`
    (e.g. `trained_with`: how it was made)."""
    bound = lambda b: [float(x) for x in np.broadcast_to(np.asarray(b, np.float32), (actor.act_dim,))]  # noqa: E731
    return {"act_dim": int(actor.act_dim), "hidden": [int(h) for h in actor.hidden], "activation": actor.activation,
            "squash": actor.squash, "low": bound(actor.low), "high": bound(actor.high), **extra}


def actor_from_meta(meta: dict) -> Actor:
    return Actor(act_dim=meta["act_dim"], hidden=tuple(meta["hidden"]), activation=meta["activation"],
                 squash=meta["squash"], low=tuple(meta["low"]), high=tuple(meta["high"]))


def save_policy(path: str | Path, actor_params, meta: dict) -> None:
    from reil.data.atomic import atomic_write, make_dir

    path = Path(path)
    make_dir(path.parent)
    atomic_write(path, flax.serialization.msgpack_serialize(jax.device_get(actor_params)))
    atomic_write(path.with_suffix(".json"), json.dumps(meta, indent=2, sort_keys=True).encode())


def load_policy(path: str | Path):
    """Returns (params, meta, jitted act function `act(params, obs)`)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"policy checkpoint not found: {path}")
    meta_path = path.with_suffix(".json")
    if not meta_path.exists():
        raise FileNotFoundError(f"policy metadata not found: {meta_path}")
    try:
        meta = json.loads(meta_path.read_text())
        params = flax.serialization.msgpack_restore(path.read_bytes())
    except Exception as e:  # noqa: BLE001 - any decoding failure means a corrupt file
        raise ValueError(f"corrupt policy checkpoint {path}: {e}") from None
    missing = [k for k in POLICY_META_FIELDS if not isinstance(meta, dict) or k not in meta]
    if missing:
        raise ValueError(f"policy metadata {meta_path} lacks {', '.join(missing)} (not a reil policy sidecar)")
    try:
        actor = actor_from_meta(meta)
    except (TypeError, ValueError) as e:
        raise ValueError(f"policy metadata {meta_path} does not describe an actor: {e}") from None
    return params, meta, jax.jit(actor.apply)


POLICY_META_FIELDS = ("act_dim", "hidden", "activation", "squash", "low", "high")  # what `actor_from_meta` reads


def call_batched(obs, obs_dim: int, action_shape: tuple, run) -> np.ndarray:
    """`policy(obs) -> action` for one observation `(obs_dim,)` or a batch `(N, obs_dim)`, over
    `run`, a function of a float32 batch; one line naming the shapes for anything else."""
    x = np.asarray(obs, np.float32)
    batched = x.ndim == 2
    if x.shape[-1:] != (obs_dim,) or x.ndim > 2:
        raise ValueError(f"policy expects observations of shape ({obs_dim},) or (N, {obs_dim}), got {x.shape}")
    a = np.asarray(run(x if batched else x[None]))
    return a.reshape((a.shape[0], *action_shape)) if batched else a[0].reshape(action_shape)


class Policy:
    """A deterministic acting policy, `policy(obs) -> action`: NumPy in, NumPy out, one
    observation or a batch of them (a leading axis). It also has the loop's `reset`/`act`, so
    `reil.interaction.loop.run_episode` and a robot's adapter can run it as the agent."""

    def __init__(self, actor: Actor, params, obs_dim: int, action_shape: tuple[int, ...] | None = None,
                 meta: dict | None = None):
        self.actor, self.params, self.obs_dim = actor, params, int(obs_dim)
        self.action_shape = tuple(action_shape) if action_shape is not None else (int(actor.act_dim),)
        self.meta = dict(meta or {})
        self._apply = jax.jit(actor.apply)

    @property
    def low(self) -> np.ndarray:
        return self._bound(self.actor.low)

    @property
    def high(self) -> np.ndarray:
        return self._bound(self.actor.high)

    def _bound(self, b) -> np.ndarray:
        return np.broadcast_to(np.asarray(b, np.float32), (self.actor.act_dim,)).reshape(self.action_shape)

    def __call__(self, obs) -> np.ndarray:
        return call_batched(obs, self.obs_dim, self.action_shape, lambda x: self._apply(self.params, x))

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        return self(obs)
