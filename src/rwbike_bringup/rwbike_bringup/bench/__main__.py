"""``python -m rwbike_bringup.bench``: run the bench (:func:`rwbike_bringup.bench.cli.main`)."""

import sys

from rwbike_bringup.bench.cli import main

sys.exit(main())
