"""Helpers shared by the CLI commands. Their home is `reil.errors` (any layer may raise a
`UserError`); re-exported here for the commands that still import them from `reil.cli.common`."""
from reil.errors import UserError, parse_overrides, user_errors  # noqa: F401  (re-export)
