"""docs/cli.md is what the commands' definitions generate (regenerate it with
`python -m reil.cli.reference > docs/cli.md`)."""
from pathlib import Path

from reil.cli.reference import cli_reference

CLI_MD = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def test_the_cli_reference_is_up_to_date():
    want = cli_reference()
    assert CLI_MD.read_text() == want, "docs/cli.md is stale: run `python -m reil.cli.reference > docs/cli.md`"


def test_the_reference_has_every_command_and_subcommand():
    from reil.cli.main import COMMANDS

    text = cli_reference()
    for name in COMMANDS:
        assert f"## `reil {name}`" in text
    for sub in ("bench cartpole", "bench nav", "expert train", "expert check"):
        assert f"## `reil {sub}`" in text
