"""``python -m checker.vnncomp {prepare,run} ...``: what the shell scripts call."""
import sys

from checker.vnncomp.adaptor import main

sys.exit(main())
