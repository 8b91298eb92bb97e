"""``python -m coopbeam_rt.cli ...``: the same CLI as the ``coopbeam-rt`` console script."""

import sys

from coopbeam_rt.cli import main

sys.exit(main())
