"""`python -m sdfmesh.cli`: the `sdfmesh` command."""

import sys

from . import main

sys.exit(main())
