"""Protocols: how a task is run end to end (CartPole: one JAX engine; navigation: NavRun)."""
