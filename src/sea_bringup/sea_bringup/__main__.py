"""`python -m sea_bringup {stand,train} ...`: the bring-up of `make stand` and `make train`."""

import sys

from sea_bringup.bringup import main

sys.exit(main())
