"""`python -m iec_motion serve ...`: the same as the `iec-motion` command."""

import sys

from .cli import main

sys.exit(main())
