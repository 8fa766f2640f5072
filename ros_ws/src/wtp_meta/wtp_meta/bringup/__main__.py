"""``python -m wtp_meta.bringup``: the bringup command."""

import sys

from wtp_meta.bringup.command import main

sys.exit(main())
