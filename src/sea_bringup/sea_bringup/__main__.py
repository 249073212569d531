"""`python -m sea_bringup {stand,train,evaluate} ...`: the bring-up of `make stand`, `make train`, an evaluation."""

import sys

from sea_bringup.bringup import main

sys.exit(main())
