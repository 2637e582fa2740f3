"""`python -m mjx_biped`: the same command line as `mjx-biped`."""

import sys

from .cli import main

sys.exit(main())
