"""``python -m checker ...`` = the ``checker`` console script."""
import sys

from checker.cli import main

sys.exit(main())
