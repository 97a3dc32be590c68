"""`python -m gpn_hil.cli`, the same as the `gpn-hil` command."""

import sys

from gpn_hil.cli.main import main

sys.exit(main())
