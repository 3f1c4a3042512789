"""`python -m experiments.cli ...` runs the dexsim command line."""

import sys

from experiments.cli import main

sys.exit(main())
