"""`python -m reil ...` is the `reil` command."""
import sys

from reil.cli.main import main

sys.exit(main())
