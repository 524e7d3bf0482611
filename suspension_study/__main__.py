"""``python -m suspension_study``: the ``study`` command line."""

import sys

from suspension_study.study.cli.entry import main

sys.exit(main())
