"""`python -m reach.cli`: the `reach` command."""
import sys

from reach.cli.main import main

sys.exit(main())
